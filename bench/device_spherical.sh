#!/usr/bin/env bash
# The spherical robot's H100 measurements of issue 5 in one call: DDPG time to result per seed
# (each cut at TTR_LIMIT_S seconds), then the env-only throughput. Each step writes under $OUT as
# it finishes, so a call cut at its limit keeps what ran.
#   source .whl/prelude.sh && bash bench/device_spherical.sh   (device tool, carry .whl)
set -u
OUT=${OUT:-runs/device_spherical}
SEEDS=${SEEDS:-0}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,clocks.sm,clocks.max.sm,power.draw,temperature.gpu --format=csv > "$OUT/gpu.csv" 2>&1
for seed in ${SEEDS//,/ }; do
  timeout "${TTR_LIMIT_S:-300}" python3 -m bench.time_to_result experiments/spherical_ddpg.toml \
    --out "$OUT/ttr_ddpg" --seeds "$seed" ${TTR_SETS:-} > "$OUT/ttr_seed$seed.log" 2>&1
  echo "seed $seed rc $?"; tail -n 3 "$OUT/ttr_seed$seed.log"
done
if [ "${THROUGHPUT:-1}" = 1 ]; then
  timeout "${THROUGHPUT_LIMIT_S:-240}" python3 -m bench.spherical_throughput --out "$OUT" \
    --sizes "${SIZES:-1024,4096,16384,65536}" --steps 10 > "$OUT/throughput.log" 2>&1
  tail -n 6 "$OUT/throughput.log"
fi
