#!/usr/bin/env bash
# The multi-GPU records in one device call on a host of 2 or more GPUs (kind nvidia-h100-x2),
# after `source .whl/prelude.sh`; each command compares all GPUs with the first:
#   OUT=DIR BENCH_COMMIT=$(git rev-parse HEAD) bash bench/device_scaling.sh
# 1. the 64-member Panda Double DQN sweep (16 seeds x 4 learning rates, experiments/panda_ddqn_strict.toml),
#    member axis over all GPUs vs on one: speed-up and the members' largest differences;
# 2. one large balancer DDPG run (ENVS_SETS: N = 1024 by default) with its envs sharded over all GPUs
#    vs on one: env steps/s and time to the flag criterion.
# Each writes its record into $OUT/results (scaling_sweep_panda_ddqn_<device class>.json,
# scaling_envs_balancer_ddpg_<device class>.json); copy them to bench/results/ and run `python -m
# bench report`. The copy of the tree on the device has no git, hence BENCH_COMMIT. NVLink
# multicast must stay off (the device docs): refused otherwise.
set -u
if [ "${NCCL_NVLS_ENABLE:-}" != 0 ]; then
  echo "NCCL_NVLS_ENABLE is '${NCCL_NVLS_ENABLE:-unset}': keep NVLink multicast off (NCCL_NVLS_ENABLE=0)" >&2
  exit 2
fi
OUT=${OUT:-runs/device_scaling}
SWEEP_LIMIT_S=${SWEEP_LIMIT_S:-300}
ENVS_LIMIT_S=${ENVS_LIMIT_S:-260}
ENVS_SETS=${ENVS_SETS:-"--set train.num_envs=1024 --set train.chunk_env_steps=131072 --set train.total_env_steps=2097152 --set replay.batch_size=512"}
mkdir -p "$OUT"
nvidia-smi --query-gpu=index,name,clocks.sm,clocks.max.sm,power.draw,temperature.gpu --format=csv > "$OUT/gpu.csv" 2>&1
timeout "$SWEEP_LIMIT_S" python -m bench scaling sweep --out "$OUT/results" > "$OUT/sweep.log" 2>&1
echo "sweep: rc $?"; grep -v -i warp "$OUT/sweep.log" | tail -n 3
# shellcheck disable=SC2086  # ENVS_SETS is a list of arguments
timeout "$ENVS_LIMIT_S" python -m bench scaling envs $ENVS_SETS --out "$OUT/results" > "$OUT/envs.log" 2>&1
echo "envs: rc $?"; grep -v -i warp "$OUT/envs.log" | tail -n 3
