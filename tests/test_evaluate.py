"""Greedy evaluation: episode counting over parallel envs and the env's own final-step metrics."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs_mjx.core import AutoReset, Discrete, EnvSpec, State, pytree_dataclass
from jaxrl_robots.evaluate import computed_from, make_evaluate


@pytree_dataclass
class CountInfo:
    steps: jax.Array
    goal: jax.Array


@dataclasses.dataclass(frozen=True)
class Countdown:
    """Each episode lasts `goal` steps, goal drawn from {1, ..., 5} at reset; action 1 at the last
    step is a success. Own metrics: `steps_taken` and the constant `seven`."""

    @property
    def spec(self) -> EnvSpec:
        return EnvSpec(obs_shape=(1,), action=Discrete(2), max_steps=5)

    def reset(self, key: jax.Array) -> State:
        key_goal, key_env = jax.random.split(key)
        goal = jax.random.randint(key_goal, (), 1, 6)
        obs = jnp.zeros((1,), jnp.float32)
        zero = jnp.zeros((), jnp.float32)
        return State(obs=obs, reward=zero, terminated=jnp.zeros((), bool), truncated=jnp.zeros((), bool),
                     final_obs=obs, physics=obs, info=CountInfo(steps=jnp.zeros((), jnp.int32), goal=goal),
                     metrics={"success": zero, "steps_taken": zero, "seven": zero + 7.0}, key=key_env)

    def step(self, state: State, action: jax.Array) -> State:
        steps = state.info.steps + 1
        last = steps >= state.info.goal
        obs = steps.astype(jnp.float32)[None]
        success = (last & (action == 1)).astype(jnp.float32)
        return dataclasses.replace(
            state, obs=obs, reward=success, terminated=last, truncated=jnp.zeros((), bool), final_obs=obs,
            info=CountInfo(steps=steps, goal=state.info.goal),
            metrics={"success": success, "steps_taken": steps.astype(jnp.float32), "seven": jnp.float32(7.0)})


@pytest.mark.parametrize(("num_envs", "episodes_per_env"), [(1, 12), (4, 3), (12, 1)])
def test_final_metrics_average_the_last_step_of_each_counted_episode(num_envs, episodes_per_env):
    always_one = lambda _, obs: jnp.ones((obs.shape[0],), jnp.int32)  # noqa: E731
    evaluate = jax.jit(make_evaluate(AutoReset(Countdown()), always_one, num_envs, episodes_per_env))
    result = jax.device_get(evaluate(None, jax.random.key(0))).as_dict()
    assert result["episodes"] == 12.0 and result["success_rate"] == 1.0
    assert set(result) == {"episodes", "success_rate", "mean_return", "mean_length", "steps", "final_steps_taken",
                           "final_seven"}
    # The loop runs until the env with the longest counted episodes is done: one env's are all of them.
    length_sum = result["mean_length"] * 12
    assert result["steps"] * num_envs >= length_sum and result["steps"] <= episodes_per_env * 5
    if num_envs == 1:
        assert result["steps"] == length_sum
    # The episode's last step count is its length; a metric constant over steps averages to itself.
    assert result["final_steps_taken"] == pytest.approx(result["mean_length"])
    assert result["final_seven"] == pytest.approx(7.0)
    assert 1.0 <= result["mean_length"] <= 5.0
    np.testing.assert_allclose(result["mean_return"], 1.0)


@dataclasses.dataclass(frozen=True)
class Restarting(AutoReset):
    """AutoReset without `step_batch_without_restart`: `make_evaluate` restarts ended envs."""

    step_batch_without_restart = None


@pytest.mark.parametrize("name", ["cartpole", "acrobot", "pendulum"])
def test_one_episode_per_env_needs_no_restarts_and_gives_the_same_result(name):
    """With one counted episode per env the check steps without restarts; its result is the
    restarting one's, bit for bit (a noisy policy, so episodes end at different steps)."""
    import envs_mjx

    env = envs_mjx.make(name)
    space = env.spec.action

    def policy(_, obs):  # row by row, as a greedy policy: a pseudo-random function of each env's observation
        noise = jnp.sin(jnp.sum(obs, axis=-1) * 1e3)
        if isinstance(space, Discrete):
            return jnp.floor((noise + 1.0) / 2.0 * space.n).astype(jnp.int32).clip(0, space.n - 1)
        return 2.0 * noise[:, None] * jnp.ones(space.shape)

    evaluations = [make_evaluate(wrap(env), policy, 16, 1) for wrap in (AutoReset, Restarting)]
    both = jax.jit(lambda key: [evaluate(None, key) for evaluate in evaluations])  # one compile for the pair
    results = [result.as_dict() for result in jax.device_get(both(jax.random.key(3)))]
    assert results[0] == results[1]
    assert results[0]["episodes"] == 16.0


def test_computed_from_keeps_values_and_makes_every_leaf_batched_under_vmap():
    """The check's loop carry starts batched over an outer vmap (a sweep's members), so vmap batches
    the loop body once; values are untouched, and without a vmap XLA folds the select away."""
    tree = {"zeros": jnp.zeros((3,), jnp.float32), "flag": jnp.ones((), bool), "count": jnp.arange(2),
            "key": jax.random.split(jax.random.key(5), 2)}
    keys = jax.random.split(jax.random.key(0), 4)
    jax.vmap(lambda k: tree, out_axes=None)(keys)  # constants stay unbatched by themselves ...
    with pytest.raises(ValueError, match="out_axes"):  # ... and are batched once computed from the key
        jax.vmap(lambda k: computed_from(k, tree["zeros"]), out_axes=None)(keys)
    batched = jax.vmap(lambda k: computed_from(k, tree))(keys)
    for name in ("zeros", "flag", "count"):
        np.testing.assert_array_equal(batched[name], np.broadcast_to(tree[name], (4, *tree[name].shape)))
    np.testing.assert_array_equal(jax.random.key_data(batched["key"][2]), jax.random.key_data(tree["key"]))
    hlo = jax.jit(computed_from).lower(keys[0], tree).compile().as_text()
    assert " select(" not in hlo


def test_a_vmapped_evaluation_is_each_keys_evaluation():
    always_one = lambda _, obs: jnp.ones((obs.shape[0],), jnp.int32)  # noqa: E731
    evaluate = make_evaluate(AutoReset(Countdown()), always_one, 3, 2)
    keys = jax.random.split(jax.random.key(7), 3)
    together = jax.device_get(jax.jit(jax.vmap(evaluate, in_axes=(None, 0)))(None, keys))
    for i, key in enumerate(keys):
        alone = jax.device_get(jax.jit(evaluate)(None, key))
        assert jax.tree.map(lambda x, i=i: x[i], together).as_dict() == alone.as_dict()
