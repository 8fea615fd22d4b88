"""`AutoReset.step_batch` (restarts computed only for the envs that ended) against
`jax.vmap(AutoReset.step)` (a restart for every env, kept where it ended): the same states, step
after step, with one round of restarts and with several (more ended than there are slots).

The Panda task (a `reset_from` that keeps the pose and draws targets) and CartPole (a plain
`reset`), both cheap to compile; each shape is compiled once.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs_mjx.classic import CartPole
from envs_mjx.core import AutoReset, step_batch
from envs_mjx.panda import PandaReach, PandaReachConfig

NUM_ENVS, STEPS = 16, 60
# Short Panda episodes (timeout 6 steps, a loose tolerance) so that many end at once.
PANDA = PandaReach(PandaReachConfig(timeout_steps=6, tolerance_m=0.2))


@functools.cache
def rollouts(env_name: str, reset_slots: int | None):
    """(per-example vmapped states, step_batch states), each stacked over STEPS, as numpy."""
    inner = PANDA if env_name == "panda" else CartPole()
    env = AutoReset(inner, reset_slots=reset_slots)
    n_actions = env.spec.action.n

    @jax.jit
    def run(key):
        start = jax.vmap(env.reset)(jax.random.split(key, NUM_ENVS))
        actions = jax.random.randint(key, (STEPS, NUM_ENVS), 0, n_actions)

        def body(carry, action):
            vmapped, batched = carry
            vmapped = jax.vmap(env.step)(vmapped, action)
            batched = env.step_batch(batched, action)
            return (vmapped, batched), (vmapped, batched)

        return jax.lax.scan(body, (start, start), actions)[1]

    return jax.tree.map(as_numpy, run(jax.random.key(7)))


def as_numpy(x):
    return np.asarray(jax.random.key_data(x) if jnp.issubdtype(x.dtype, jax.dtypes.prng_key) else x)


@pytest.mark.parametrize("env_name", ["panda", "cartpole"])
@pytest.mark.parametrize("reset_slots", [None, 1, 2], ids=lambda s: f"slots={s}")
def test_step_batch_equals_vmapped_step(env_name, reset_slots):
    vmapped, batched = rollouts(env_name, reset_slots)
    for a, b in zip(jax.tree.leaves(vmapped), jax.tree.leaves(batched), strict=True):
        np.testing.assert_array_equal(a, b)
    ended = vmapped.metrics["done"].sum(axis=1)  # (STEPS,) episodes ended at each step
    assert ended.sum() > 10  # restarts happened ...
    slots = -(-NUM_ENVS // 8) if reset_slots is None else reset_slots
    assert ended.max() > slots  # ... and at some step more than one round of them


def test_step_batch_keeps_the_final_observation_and_restarts_the_episode():
    vmapped, batched = rollouts("panda", 1)
    done = batched.metrics["done"].astype(bool)
    np.testing.assert_array_equal(batched.info.steps[done], 0)  # a fresh episode
    assert np.all(batched.info.steps[~done] > 0)
    assert np.any(batched.final_obs[done] != batched.obs[done])  # the ended episode's last observation


def test_step_batch_of_a_bare_env_is_the_vmapped_step():
    env = CartPole()
    state = jax.vmap(env.reset)(jax.random.split(jax.random.key(0), 4))
    action = jnp.array([0, 1, 1, 0])
    expected = jax.vmap(env.step)(state, action)
    got = step_batch(env, state, action)
    for a, b in zip(jax.tree.leaves(expected), jax.tree.leaves(got), strict=True):
        np.testing.assert_array_equal(as_numpy(a), as_numpy(b))
