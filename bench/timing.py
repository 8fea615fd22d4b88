"""Timing a compiled program the way every bench script reports it: compile apart, best of repeats."""

from __future__ import annotations

import time
from collections.abc import Callable

import jax
import jax.numpy as jnp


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
