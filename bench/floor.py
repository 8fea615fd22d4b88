"""The physical floor of an env step: FLOPs and bytes per env step, and the H100 rate they allow.

    python -m bench floor [--envs panda_reach,balancer] [--num-envs 1024] [--out DIR]

For each env, one batched auto-reset step (`envs_mjx.core.step_batch` of N envs, compiled for this
machine's backend) is costed by XLA (`Compiled.cost_analysis()`): FLOPs, transcendental calls and
bytes accessed, each per env. XLA counts a loop body once, so for MJX envs (whose solver and
sub-steps are loops) the FLOPs and bytes are lower bounds. The least traffic a step can have is
its `State` read once and written once (the state lives in device memory between the steps of
the scan); that gives the memory floor. The ceilings divide the H100's rates by these counts:

    memory floor  copy bandwidth / (2 x state bytes)         (the most env steps/s a step allows)
    XLA's traffic copy bandwidth / XLA's bytes accessed      (what the compiled step moves)
    arithmetic    FP32 rate / (FLOPs + 20 x transcendentals) (a sin or exp as ~20 FP32 operations)

H100 rates: the device-to-device copy rate (bytes read plus written) and the bf16 matrix-product
rate measured on the device machine (the device tool's KINDS.md); these envs do element-wise FP32
arithmetic, not matrix products, so the arithmetic ceiling uses the H100 SXM's datasheet FP32 rate
instead. Writes the record `floor` (`bench.record`, kind floor, data {envs: {env: counts and
ceilings}, the H100 rates used}) into the results folder (`--out`, default bench/results) after
each env, replacing the file of that device class.
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp

import envs_mjx
from bench import record
from bench.timing import device_kind, make_random_actions, versions
from envs_mjx.core import AutoReset, step_batch

H100_COPY_BYTES_PER_S = 3.0e12  # KINDS.md: device-to-device copy, read + written
H100_BF16_MATMUL_FLOPS = 798e12  # KINDS.md: 8192^3 bf16 product
H100_FP32_FLOPS = 67e12  # NVIDIA H100 SXM datasheet, FP32 (non-tensor)
TRANSCENDENTAL_FLOPS = 20


def state_bytes(state) -> int:
    """Bytes of a State pytree (PRNG keys as their raw data)."""
    def size(x) -> int:
        if jnp.issubdtype(x.dtype, jax.dtypes.prng_key):
            x = jax.random.key_data(x)
        return x.size * x.dtype.itemsize
    return sum(size(x) for x in jax.tree.leaves(state))


def cost_of_step(name: str, num_envs: int) -> dict:
    """Per-env counts of one batched auto-reset step of env `name` at `num_envs` envs."""
    env = AutoReset(envs_mjx.make(name))
    states = jax.vmap(env.reset)(jax.random.split(jax.random.key(0), num_envs))
    actions = make_random_actions(env.spec.action)(jax.random.key(1), num_envs)
    compiled = jax.jit(lambda s, a: step_batch(env, s, a)).lower(states, actions).compile()
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost  # older jax: one dict per computation
    per_env = state_bytes(states) / num_envs
    flops = cost.get("flops", 0.0) / num_envs
    transcendentals = cost.get("transcendentals", 0.0) / num_envs
    accessed = cost.get("bytes accessed", 0.0) / num_envs
    return {
        "env": name, "num_envs": num_envs, "backend": jax.default_backend(),
        "flops_per_env_step": flops, "transcendentals_per_env_step": transcendentals,
        "xla_bytes_accessed_per_env_step": accessed, "state_bytes_per_env": per_env,
        "h100_ceiling_env_steps_per_s": {
            "memory_floor": H100_COPY_BYTES_PER_S / (2 * per_env),
            "xla_traffic": H100_COPY_BYTES_PER_S / accessed if accessed else None,
            "arithmetic": H100_FP32_FLOPS / (flops + TRANSCENDENTAL_FLOPS * transcendentals),
        },
    }


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m bench floor", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", default="panda_reach,balancer")
    parser.add_argument("--num-envs", type=int, default=1024)
    parser.add_argument("--out", default=None, help="results folder; default bench/results")
    args = parser.parse_args(argv)
    entries = {}
    for name in [s.strip() for s in args.envs.split(",") if s.strip()]:
        entries[name] = cost_of_step(name, args.num_envs)
        data = {"envs": entries, "h100_copy_bytes_per_s": H100_COPY_BYTES_PER_S, "h100_fp32_flops": H100_FP32_FLOPS,
                "h100_bf16_matmul_flops": H100_BF16_MATMUL_FLOPS}
        record.write("floor", "floor", data, device=device_kind(), command=record.command_line("bench.floor", argv),
                     folder=args.out, versions=versions())
        ceiling = entries[name]["h100_ceiling_env_steps_per_s"]
        print(f"{name}: {entries[name]['flops_per_env_step']:.0f} FLOPs, "
              f"{entries[name]['state_bytes_per_env']:.0f} state bytes per env step; H100 ceilings "
              + ", ".join(f"{k} {v:.3g}" for k, v in ceiling.items() if v), flush=True)
    return entries


if __name__ == "__main__":
    main()
