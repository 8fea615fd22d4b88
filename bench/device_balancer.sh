#!/usr/bin/env bash
# The balancer measurements of issue 4 on the GPU machine, in one call, most important first;
# each step writes under $OUT as it finishes, so a call cut at its limit keeps what ran.
#   source .whl/prelude.sh && bash bench/device_balancer.sh   (device tool, carry .whl)
set -u
OUT=${OUT:-runs/device_balancer}
SEEDS=${SEEDS:-0,1,2,3,4}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,clocks.sm,clocks.max.sm,power.draw,temperature.gpu --format=csv > "$OUT/gpu.csv" 2>&1
for algo in ${ALGOS:-ddpg d4pg}; do
  python3 -m bench.time_to_result "experiments/balancer_$algo.toml" --out "$OUT/ttr_$algo" --seeds "$SEEDS" \
    > "$OUT/ttr_$algo.log" 2>&1
  tail -n 7 "$OUT/ttr_$algo.log"
done
if [ "${THROUGHPUT:-1}" = 1 ]; then
  python3 -m bench.balancer_throughput --out "$OUT" --sizes 1024,4096,16384,65536 --steps 20 \
    > "$OUT/throughput.log" 2>&1
  tail -n 6 "$OUT/throughput.log"
fi
