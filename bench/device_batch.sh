#!/usr/bin/env bash
# Run a list of bench commands on the GPU machine in one call, most important first, each cut at
# its own limit and none started past the call's deadline; each writes under $OUT as it finishes,
# so a call cut short keeps what ran. One step per line of STEPS_FILE: "LIMIT_S NAME COMMAND...";
# a bench command writes its record where its --out / --results says, e.g. "$OUT/results".
#   source .whl/prelude.sh && DEADLINE_S=560 bash bench/device_batch.sh steps.txt   (device tool)
set -u
OUT=${OUT:-runs/device_batch}
DEADLINE_S=${DEADLINE_S:-560}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,clocks.sm,clocks.max.sm,power.draw,temperature.gpu --format=csv > "$OUT/gpu.csv" 2>&1
start=$SECONDS
while read -r limit name cmd; do
  [ -z "$limit" ] || [ "${limit:0:1}" = "#" ] && continue
  left=$((DEADLINE_S - (SECONDS - start)))
  if [ "$left" -lt 30 ]; then echo "skip $name: ${left} s left"; continue; fi
  [ "$limit" -gt "$left" ] && limit=$left
  t0=$SECONDS
  OUT="$OUT" timeout "$limit" bash -c "$cmd" > "$OUT/$name.log" 2>&1
  echo "$name: rc $? in $((SECONDS - t0)) s (limit $limit)"; grep -v -i warp "$OUT/$name.log" | tail -n 4
done < "$1"
