"""Timing a compiled program the way every bench script reports it (compile apart, best of repeats),
and the pieces the env benches share: a random-action env rollout, a MuJoCo C rollout rate, a record's header."""

from __future__ import annotations

import importlib.metadata
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import rollout as mj_rollout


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


def make_env_rollout(env, num_envs: int, steps: int):
    """jit: key -> episodes ended, over `steps` auto-reset steps of `num_envs` envs under uniform
    random actions in the env's Box bounds; reset included, one `lax.scan`. env: an AutoReset."""
    low, high = (jnp.asarray(b, jnp.float32) for b in (env.spec.action.low, env.spec.action.high))

    def run(key):
        state = jax.vmap(env.reset)(jax.random.split(key, num_envs))

        def body(carry, key_t):
            action = jax.random.uniform(key_t, (num_envs, low.shape[0]), minval=low, maxval=high)
            carry = jax.vmap(env.step)(carry, action)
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


def run_header() -> dict:
    """Device kind, library versions, float dtype and matmul precision: the head of every record."""
    return {"device": jax.devices()[0].device_kind, "jax": jax.__version__, "mujoco": mujoco.__version__,
            "mujoco_mjx": importlib.metadata.version("mujoco-mjx"), "float": str(jnp.zeros(()).dtype),
            "matmul_precision": str(jax.config.jax_default_matmul_precision)}
