#!/usr/bin/env bash
# The balancer's GPU records in one device call, most important first: DDPG and D4PG time to
# result over SEEDS, then the env-only throughput against MuJoCo C. Each command writes its record
# under $OUT/results as it goes, so a call cut at its limit keeps what ran; copy them to
# bench/results/ and run `python -m bench report`. The copy of the tree on the device has no git:
# pass the commit, BENCH_COMMIT=$(git rev-parse HEAD), for the records to name it.
#   source .whl/prelude.sh && BENCH_COMMIT=... bash bench/device_balancer.sh   (device tool, carry .whl)
set -u
OUT=${OUT:-runs/device_balancer}
SEEDS=${SEEDS:-0,1,2,3,4}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,clocks.sm,clocks.max.sm,power.draw,temperature.gpu --format=csv > "$OUT/gpu.csv" 2>&1
for algo in ${ALGOS:-ddpg d4pg}; do
  python3 -m bench.time_to_result "experiments/balancer_$algo.toml" --out "$OUT/ttr_$algo" --seeds "$SEEDS" \
    --results "$OUT/results" > "$OUT/ttr_$algo.log" 2>&1
  tail -n 7 "$OUT/ttr_$algo.log"
done
if [ "${THROUGHPUT:-1}" = 1 ]; then
  python3 -m bench.balancer_throughput --out "$OUT/results" --sizes 1024,4096,16384,65536 --steps 20 \
    > "$OUT/throughput.log" 2>&1
  tail -n 6 "$OUT/throughput.log"
fi
