#!/usr/bin/env bash
# The spherical robot's GPU records in one device call: DDPG time to result over SEEDS (one
# process per seed, all cut at TTR_LIMIT_S), then the env-only throughput at SIZES against MuJoCo C.
# Each command writes its record under $OUT/results as it goes (time to result after every seed),
# so a call cut at its limit keeps what ran; copy them to bench/results/ and run `python -m bench
# report`. The copy of the tree on the device has no git: pass BENCH_COMMIT=$(git rev-parse HEAD).
#   source .whl/prelude.sh && BENCH_COMMIT=... bash bench/device_spherical.sh   (device tool, carry .whl)
set -u
OUT=${OUT:-runs/device_spherical}
SEEDS=${SEEDS:-0}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,clocks.sm,clocks.max.sm,power.draw,temperature.gpu --format=csv > "$OUT/gpu.csv" 2>&1
# shellcheck disable=SC2086  # TTR_SETS is a list of arguments
timeout "${TTR_LIMIT_S:-300}" python3 -m bench.time_to_result experiments/spherical_ddpg.toml \
  --out "$OUT/ttr_ddpg" --seeds "$SEEDS" --results "$OUT/results" ${TTR_SETS:-} > "$OUT/ttr_ddpg.log" 2>&1
echo "time to result rc $?"; tail -n 3 "$OUT/ttr_ddpg.log"
if [ "${THROUGHPUT:-1}" = 1 ]; then
  timeout "${THROUGHPUT_LIMIT_S:-240}" python3 -m bench.spherical_throughput --out "$OUT/results" \
    --sizes "${SIZES:-1024,4096,16384,65536}" --steps 10 > "$OUT/throughput.log" 2>&1
  tail -n 6 "$OUT/throughput.log"
fi
