"""Timing a compiled program the way every bench script reports it (compile apart, best of repeats),
and the pieces the env benches share: a random-action env rollout, a MuJoCo C rollout rate, and what
a record says of the run (device, versions)."""

from __future__ import annotations

import importlib.metadata
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from envs_mjx.core import ActionSpace, Discrete, step_batch


def compile_and_best(run: Callable[[jax.Array], object], repeats: int = 3) -> tuple[float, float]:
    """(seconds of the first call, compile included; best of `repeats` later calls), each on a fresh key.

    run: a jitted function of a PRNG key; the clock stops when its outputs are ready.
    """
    start = time.perf_counter()
    jax.block_until_ready(run(jax.random.key(0)))
    first_s = time.perf_counter() - start
    times = []
    for i in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(run(jax.random.key(i + 1)))
        times.append(time.perf_counter() - start)
    return first_s, min(times)


def make_random_actions(space: ActionSpace) -> Callable[[jax.Array, int], jax.Array]:
    """(key, num_envs) -> actions drawn uniformly from `space`, batched: Discrete (num_envs,) int32
    indices by `jax.random.randint`; Box (num_envs, *shape) float32 in [low, high]."""
    if isinstance(space, Discrete):
        return lambda key, num_envs: jax.random.randint(key, (num_envs,), 0, space.n)
    low, high = (jnp.asarray(b, jnp.float32) for b in (space.low, space.high))
    return lambda key, num_envs: jax.random.uniform(key, (num_envs, *space.shape), minval=low, maxval=high)


def make_env_rollout(env, num_envs: int, steps: int):
    """jit: key -> episodes ended, over `steps` auto-reset steps of `num_envs` envs under uniform
    random actions of the env's action space (`make_random_actions`); reset included, one `lax.scan`.
    env: an AutoReset."""
    random_actions = make_random_actions(env.spec.action)

    def run(key):
        state = jax.vmap(env.reset)(jax.random.split(key, num_envs))

        def body(carry, key_t):
            carry = step_batch(env, carry, random_actions(key_t, num_envs))
            return carry, jnp.sum(carry.metrics["done"])

        _, done = jax.lax.scan(body, state, jax.random.split(key, steps))
        return jnp.sum(done)

    return jax.jit(run)


def time_env(env, num_envs: int, steps: int) -> dict:
    """Compile seconds and best-of-3 env steps/s of `make_env_rollout`."""
    compile_s, best_s = compile_and_best(make_env_rollout(env, num_envs, steps))
    return {"num_envs": num_envs, "steps": steps, "compile_s": compile_s, "best_s": best_s,
            "env_steps_per_s": num_envs * steps / best_s}


def mujoco_rollout_rate(model, control, threads: int) -> float:
    """Physics steps/s of `mujoco.rollout` of control (B, T, nu) open-loop from the model's
    initial state on `threads` threads, after a short warm-up of the thread pool."""
    data = [mujoco.MjData(model) for _ in range(threads)]
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state0 = np.zeros(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, data[0], state0, spec)
    initial = np.repeat(state0[None], control.shape[0], axis=0)
    mj_rollout.rollout(model, data, initial[:1], control[:1, :10])
    start = time.perf_counter()
    mj_rollout.rollout(model, data, initial, control)
    return control.shape[0] * control.shape[1] / (time.perf_counter() - start)


def versions() -> dict:
    """Library versions, float dtype and matmul precision of this process: a record's `versions`."""
    return {"jax": jax.__version__, "mujoco": mujoco.__version__,
            "mujoco_mjx": importlib.metadata.version("mujoco-mjx"), "float": str(jnp.zeros(()).dtype),
            "matmul_precision": str(jax.config.jax_default_matmul_precision)}


def device_kind() -> str:
    """The device the compiled programs of this process run on, as a record's `device`."""
    return jax.devices()[0].device_kind


def mjx_vs_c_data(env: str, config, records: list[dict], single: float, c_actions: int, multi: float, threads: int,
                  batch: int, steps: int) -> dict:
    """The `data` of an env_throughput record of an MJX env against MuJoCo C on the same model: the
    env's physics settings, the MJX sizes, and both C rates as the references timed once."""
    return {
        "env": env, "substeps": config.substeps, "timestep_s": config.timestep_s,
        "solver_iterations": config.solver_iterations,
        "references": {"mujoco_c_1_thread": {"env_steps_per_s": single, "actions": c_actions},
                       "mujoco_rollout": {"env_steps_per_s": multi, "threads": threads, "batch": batch,
                                          "actions": steps}},
        "records": sorted(records, key=lambda r: r["num_envs"]),
    }
