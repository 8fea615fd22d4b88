"""Greedy roll-outs: consecutive episodes per env (state carried over by the env's auto-reset)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from envs_mjx.core import AutoReset, pytree_dataclass


@pytree_dataclass
class EvalResult:
    """Totals over the counted episodes (the first `episodes_per_env` of each env): () float32 each."""

    episodes: jax.Array
    successes: jax.Array
    return_sum: jax.Array
    length_sum: jax.Array

    @property
    def success_rate(self) -> jax.Array:
        return self.successes / jnp.maximum(self.episodes, 1.0)

    @property
    def mean_return(self) -> jax.Array:
        return self.return_sum / jnp.maximum(self.episodes, 1.0)

    @property
    def mean_length(self) -> jax.Array:
        return self.length_sum / jnp.maximum(self.episodes, 1.0)

    def as_dict(self) -> dict:
        return {
            "episodes": self.episodes,
            "success_rate": self.success_rate,
            "mean_return": self.mean_return,
            "mean_length": self.mean_length,
        }


def make_evaluate(
    env: AutoReset, policy: Callable[[Any, jax.Array], jax.Array], num_envs: int, episodes_per_env: int
) -> Callable[[Any, jax.Array], EvalResult]:
    """Return `evaluate(policy_state, key) -> EvalResult`.

    Each of `num_envs` envs runs `episodes_per_env` consecutive episodes with the greedy
    `policy(policy_state, obs (num_envs, ...)) -> actions`; the env's auto-reset carries over what
    it keeps (the Panda arm pose). The scan runs `episodes_per_env * max_steps` steps, the most the
    counted episodes can take; episodes past the count are ignored.
    """
    length = episodes_per_env * env.spec.max_steps

    def evaluate(policy_state: Any, key: jax.Array) -> EvalResult:
        state = jax.vmap(env.reset)(jax.random.split(key, num_envs))

        def body(carry, _):
            state, counted, totals = carry
            state = jax.vmap(env.step)(state, policy(policy_state, state.obs))
            m = state.metrics
            take = (m["done"] > 0) & (counted < episodes_per_env)
            w = take.astype(jnp.float32)
            totals = dataclasses.replace(
                totals,
                episodes=totals.episodes + jnp.sum(w),
                successes=totals.successes + jnp.sum(w * m["done_success"]),
                return_sum=totals.return_sum + jnp.sum(w * m["done_return"]),
                length_sum=totals.length_sum + jnp.sum(w * m["done_length"]),
            )
            return (state, counted + take.astype(jnp.int32), totals), None

        zero = jnp.zeros((), jnp.float32)
        totals = EvalResult(episodes=zero, successes=zero, return_sum=zero, length_sum=zero)
        counted = jnp.zeros((num_envs,), jnp.int32)
        (_, _, totals), _ = jax.lax.scan(body, (state, counted, totals), None, length=length)
        return totals

    return evaluate
