#!/usr/bin/env bash
# Run a list of bench commands on the GPU machine in one call, most important first, each cut at
# its own limit and none started past the call's deadline. One step per line of STEPS_FILE:
# "LIMIT_S NAME COMMAND..."; the step's command sees OUT=$OUT/NAME, a folder of its own, and
# writes there (e.g. "--out $OUT/sweep", "--results $OUT/results"). After the step its folder,
# with the step's log NAME.log, is packed into $OUT/NAME.tgz, so a sweep's members and policies
# come back whole (the device tool returns at most 8 files of at most 16 MiB, two folders down: at
# most 6 steps a call, beside gpu.csv and batch.log) and a call cut short keeps the steps that
# ended. Checkpoints (`*checkpoint.npz`, which hold the replay buffers) stay out of the archive;
# batch.log names an archive over 16 MiB, which would not come back.
#   source .whl/prelude.sh && DEADLINE_S=560 bash bench/device_batch.sh steps.txt   (device tool)
#   then here: tar xzf NAME.tgz   (a folder NAME/)
set -u
OUT=${OUT:-runs/device_batch}
DEADLINE_S=${DEADLINE_S:-560}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,clocks.sm,clocks.max.sm,power.draw,temperature.gpu --format=csv > "$OUT/gpu.csv" 2>&1
start=$SECONDS
while read -r limit name cmd || [ -n "$limit" ]; do
  [ -z "$limit" ] || [ "${limit:0:1}" = "#" ] && continue
  left=$((DEADLINE_S - (SECONDS - start)))
  if [ "$left" -lt 30 ]; then echo "skip $name: ${left} s left" | tee -a "$OUT/batch.log"; continue; fi
  [ "$limit" -gt "$left" ] && limit=$left
  step_out="$OUT/$name"
  mkdir -p "$step_out"
  t0=$SECONDS
  OUT="$step_out" timeout "$limit" bash -c "$cmd" < /dev/null > "$step_out/$name.log" 2>&1
  echo "$name: rc $? in $((SECONDS - t0)) s (limit $limit)" | tee -a "$OUT/batch.log"
  grep -v -i warp "$step_out/$name.log" | tail -n 4
  tar czf "$OUT/$name.tgz" --exclude='*checkpoint.npz' -C "$OUT" "$name" && rm -rf "$step_out"
  size=$(stat -c %s "$OUT/$name.tgz" 2>/dev/null || echo 0)
  if [ "$size" -gt 16777216 ]; then
    echo "$name.tgz: $size bytes, over the 16 MiB the device returns" | tee -a "$OUT/batch.log"
  fi
done < "$1"
