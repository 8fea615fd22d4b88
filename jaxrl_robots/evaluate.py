"""Greedy roll-outs: consecutive episodes per env (state carried over by the env's auto-reset)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from envs_mjx.core import EPISODE_METRICS, AutoReset, pytree_dataclass, step_batch


@pytree_dataclass
class EvalResult:
    """Totals over the counted episodes (the first `episodes_per_env` of each env): () float32 each,
    and the loop's length."""

    episodes: jax.Array
    successes: jax.Array
    return_sum: jax.Array
    length_sum: jax.Array
    final_sums: dict  # the env's own metrics (other than success) at each episode's last step, summed
    steps: jax.Array  # () int32, iterations of the roll-out loop (its cost: the longest env's counted episodes)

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
            "steps": self.steps.astype(jnp.float32),
            **{f"final_{k}": v / jnp.maximum(self.episodes, 1.0) for k, v in self.final_sums.items()},
        }


def _where(cond: jax.Array, a: Any, b: Any) -> Any:
    """`a` where `cond` (a () bool), else `b`, leaf by leaf (one env: the caller vmaps)."""
    return jax.tree.map(lambda x, y: jnp.where(cond, x, y), a, b)


def computed_from(key: jax.Array, tree: Any) -> Any:
    """`tree` unchanged, each leaf made a function of `key` (a select of the leaf with itself, which
    XLA folds away). Under an outer vmap (a sweep's members), a while loop whose whole carry is
    batched from the start batches its body once; one whose carry turns batched inside the body
    (a fresh reset's constant fields, zero totals, a counter under a batched predicate) batches the
    body again for each new pattern, the MJX step and its own loops with it."""
    pick = jax.random.key_data(key).ravel()[0] == 0
    return jax.tree.map(lambda x: jax.lax.select(jnp.broadcast_to(pick, x.shape), x, x), tree)


def make_evaluate(
    env: AutoReset, policy: Callable[[Any, jax.Array], jax.Array], num_envs: int, episodes_per_env: int
) -> Callable[[Any, jax.Array], EvalResult]:
    """Return `evaluate(policy_state, key) -> EvalResult`.

    Each of `num_envs` envs runs `episodes_per_env` consecutive episodes with the greedy
    `policy(policy_state, obs (num_envs, ...)) -> actions`; the env's auto-reset carries over what
    it keeps (the Panda arm pose). Besides success, return and length, the result averages the
    env's own metrics at each counted episode's last step (as `final_<name>`: the balancer's
    `final_distance_m` and `final_fell`, the Panda's `final_distance_m`). The loop stops once every
    env has finished its counted episodes, after at most `episodes_per_env * max_steps` steps (a
    balancer episode that reaches the flag in 200 of its 1500 steps costs 200); episodes past the
    count are ignored. With one episode per env no restart is computed
    (`AutoReset.step_batch_without_restart`): an env that has finished stays as it ended, and the
    result is the one with restarts, bit for bit, at a fraction of the compile.
    """
    length = episodes_per_env * env.spec.max_steps
    # With one episode per env nothing after it is counted: step without computing restarts.
    restarts = episodes_per_env > 1 or getattr(env, "step_batch_without_restart", None) is None

    def evaluate(policy_state: Any, key: jax.Array) -> EvalResult:
        state = jax.vmap(env.reset)(jax.random.split(key, num_envs))

        def unfinished(carry):
            t, _, counted, _ = carry
            return (t < length) & jnp.any(counted < episodes_per_env)

        def body(carry):
            t, state, counted, totals = carry
            action = policy(policy_state, state.obs)
            if restarts:
                state = step_batch(env, state, action)
            else:  # one counted episode per env, so no restarts; an env that has finished stays as it ended
                stepped = env.step_batch_without_restart(state, action)
                state = jax.vmap(_where)(counted > 0, state, stepped)
            m = state.metrics
            take = (m["done"] > 0) & (counted < episodes_per_env)
            w = take.astype(jnp.float32)
            totals = dataclasses.replace(
                totals,
                episodes=totals.episodes + jnp.sum(w),
                successes=totals.successes + jnp.sum(w * m["done_success"]),
                return_sum=totals.return_sum + jnp.sum(w * m["done_return"]),
                length_sum=totals.length_sum + jnp.sum(w * m["done_length"]),
                final_sums={k: v + jnp.sum(w * m[k]) for k, v in totals.final_sums.items()},
            )
            return t + 1, state, counted + take.astype(jnp.int32), totals

        zero = jnp.zeros((), jnp.float32)
        own = [k for k in state.metrics if k != "success" and k not in EPISODE_METRICS]
        totals = EvalResult(episodes=zero, successes=zero, return_sum=zero, length_sum=zero,
                            final_sums={k: zero for k in own}, steps=jnp.zeros((), jnp.int32))
        counted = jnp.zeros((num_envs,), jnp.int32)
        start = computed_from(key, (jnp.zeros((), jnp.int32), state, counted, totals))
        steps, _, _, totals = jax.lax.while_loop(unfinished, body, start)
        return dataclasses.replace(totals, steps=steps)

    return evaluate
