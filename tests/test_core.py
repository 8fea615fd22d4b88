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


SLOTS = (None, 1, 2)  # the reset_slots tested


@functools.cache
def rollouts(env_name: str):
    """Per-example vmapped states, and per entry of SLOTS the step_batch states, each stacked over
    STEPS, as numpy. One compiled program per env: `AutoReset.step` does not read reset_slots, so
    the vmapped roll-out is shared by the three step_batch ones it is compared with."""
    inner = PANDA if env_name == "panda" else CartPole()
    envs = [AutoReset(inner, reset_slots=slots) for slots in SLOTS]
    n_actions = envs[0].spec.action.n

    @jax.jit
    def run(key):
        start = jax.vmap(envs[0].reset)(jax.random.split(key, NUM_ENVS))
        actions = jax.random.randint(key, (STEPS, NUM_ENVS), 0, n_actions)

        def body(carry, action):
            vmapped, batched = carry
            vmapped = jax.vmap(envs[0].step)(vmapped, action)
            batched = tuple(env.step_batch(b, action) for env, b in zip(envs, batched, strict=True))
            return (vmapped, batched), (vmapped, batched)

        return jax.lax.scan(body, (start, (start,) * len(SLOTS)), actions)[1]

    vmapped, batched = jax.tree.map(as_numpy, run(jax.random.key(7)))
    return vmapped, dict(zip(SLOTS, batched, strict=True))


def as_numpy(x):
    return np.asarray(jax.random.key_data(x) if jnp.issubdtype(x.dtype, jax.dtypes.prng_key) else x)


@pytest.mark.parametrize("env_name", ["panda", "cartpole"])
@pytest.mark.parametrize("reset_slots", SLOTS, ids=lambda s: f"slots={s}")
def test_step_batch_equals_vmapped_step(env_name, reset_slots):
    vmapped, batched = rollouts(env_name)
    batched = batched[reset_slots]
    for a, b in zip(jax.tree.leaves(vmapped), jax.tree.leaves(batched), strict=True):
        np.testing.assert_array_equal(a, b)
    ended = vmapped.metrics["done"].sum(axis=1)  # (STEPS,) episodes ended at each step
    assert ended.sum() > 10  # restarts happened ...
    slots = -(-NUM_ENVS // 8) if reset_slots is None else reset_slots
    assert ended.max() > slots  # ... and at some step more than one round of them


def test_step_batch_keeps_the_final_observation_and_restarts_the_episode():
    batched = rollouts("panda")[1][1]
    done = batched.metrics["done"].astype(bool)
    np.testing.assert_array_equal(batched.info.steps[done], 0)  # a fresh episode
    assert np.all(batched.info.steps[~done] > 0)
    assert np.any(batched.final_obs[done] != batched.obs[done])  # the ended episode's last observation


def test_step_batch_of_a_bare_env_is_the_vmapped_step():
    env = CartPole()

    @jax.jit
    def both(keys, action):
        state = jax.vmap(env.reset)(keys)
        return jax.vmap(env.step)(state, action), step_batch(env, state, action)

    expected, got = both(jax.random.split(jax.random.key(0), 4), jnp.array([0, 1, 1, 0]))
    for a, b in zip(jax.tree.leaves(expected), jax.tree.leaves(got), strict=True):
        np.testing.assert_array_equal(as_numpy(a), as_numpy(b))
