"""Hindsight goal relabelling: the goal window, Panda's relabelled rewards, and the loop's wiring."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs_mjx.panda import PandaReach, PandaReachConfig, forward_kinematics
from jaxrl_robots import config, hindsight, replay
from jaxrl_robots.config import ConfigError
from jaxrl_robots.replay import Transition
from jaxrl_robots.run import build


def _line_hooks() -> hindsight.Hindsight:
    """A 1-D goal env: obs = (position, goal); success when the next position equals the goal."""

    def relabel(batch, goal):
        obs_tm1 = batch.obs_tm1.at[:, 1].set(goal[:, 0])
        obs_t = batch.obs_t.at[:, 1].set(goal[:, 0])
        reached = obs_t[:, 0] == goal[:, 0]
        return dataclasses.replace(batch, obs_tm1=obs_tm1, obs_t=obs_t, reward_t=reached.astype(jnp.float32),
                                   discount_t=1.0 - reached.astype(jnp.float32))

    return hindsight.Hindsight(achieved_goal=lambda obs: obs[..., :1], relabel=relabel)


def _line_batch(t: int, num_envs: int) -> Transition:
    """Env i moves from position 100 i + t to 100 i + t + 1, towards a goal of -1 it never reaches."""
    start = 100.0 * jnp.arange(num_envs) + t
    goal = -jnp.ones((num_envs,))
    return Transition(obs_tm1=jnp.stack([start, goal], -1), action=jnp.zeros((num_envs,), jnp.int32),
                      reward_t=jnp.zeros((num_envs,)), obs_t=jnp.stack([start + 1, goal], -1),
                      discount_t=jnp.ones((num_envs,)))


def test_window_relabels_the_oldest_step_with_a_goal_reached_within_the_horizon():
    horizon, num_envs = 5, 3
    hooks = _line_hooks()
    window = hindsight.init_window(_line_batch(0, num_envs), horizon)
    seen = set()
    for t in range(40):
        window, out, valid = hindsight.push(window, _line_batch(t, num_envs), jax.random.key(t), hooks)
        assert bool(jnp.all(valid)) == (t >= horizon - 1)
        if t < horizon - 1:
            continue
        oldest = t - horizon + 1
        np.testing.assert_array_equal(out.obs_tm1[:, 0], 100.0 * np.arange(num_envs) + oldest)
        # The goal is the position of the same env after 1 ... horizon steps from the oldest step.
        ahead = np.asarray(out.obs_t[:, 1]) - (100.0 * np.arange(num_envs) + oldest)
        assert np.all((ahead >= 1) & (ahead <= horizon))
        np.testing.assert_array_equal(out.obs_tm1[:, 1], out.obs_t[:, 1])
        np.testing.assert_array_equal(out.reward_t, (ahead == 1).astype(np.float32))
        seen.update(ahead.astype(int).tolist())
    assert seen == set(range(1, horizon + 1))  # every step of the horizon gets drawn


@pytest.mark.parametrize("observation", ["joints", "direction", "jacobian"])
def test_panda_relabel_follows_eq2_for_the_new_target(observation):
    env = PandaReach(PandaReachConfig(observation=observation))
    q = jnp.asarray([[0.1, -0.3, 0.2, -1.0, 0.4, 0.9, 0.0], [0.5, 0.2, -0.4, -0.8, 0.1, 0.3, 0.0],
                     [2.2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]])  # the last is outside the +-120 deg workspace
    old_target = jnp.asarray([[0.3, 0.2, 0.5]] * 3)
    obs = jax.vmap(env._observe)(q, old_target, forward_kinematics(q))
    batch = Transition(obs_tm1=obs, action=jnp.zeros((3,), jnp.int32), reward_t=jnp.asarray([1.0, 0.0, -1.0]),
                       obs_t=obs, discount_t=jnp.asarray([0.0, 1.0, 0.0]))
    flange = forward_kinematics(q)
    np.testing.assert_allclose(env.achieved_goal(obs), flange, atol=1e-5)

    at_flange = env.relabel(batch, flange + jnp.asarray([0.0, 0.0, 0.015]))  # within the 2 cm tolerance
    np.testing.assert_array_equal(at_flange.reward_t, [1.0, 1.0, -1.0])  # the violation stays a failure
    np.testing.assert_array_equal(at_flange.discount_t, [0.0, 0.0, 0.0])
    far = env.relabel(batch, flange + jnp.asarray([0.0, 0.0, 0.025]))
    np.testing.assert_array_equal(far.reward_t, [0.0, 0.0, -1.0])  # the old success no longer counts
    np.testing.assert_array_equal(far.discount_t, [1.0, 1.0, 0.0])

    new_target = flange + 0.1
    expected = jax.vmap(env._observe)(q, new_target, flange)  # what the env itself would observe
    np.testing.assert_allclose(env.relabel(batch, new_target).obs_tm1, expected, atol=1e-5)
    np.testing.assert_allclose(env.relabel(batch, new_target).obs_t, expected, atol=1e-5)


SHORT_PANDA = ["train.num_envs=16", "train.total_env_steps=1600", "train.chunk_env_steps=1600",
               "train.learning_starts=800", "replay.capacity=4000", "replay.win_capacity=4000",
               "replay.batch_size=32", "train.eval_envs=4"]


def test_loop_stores_the_relabelled_copies_and_their_successes():
    horizon = 10
    cfg = config.load("experiments/panda_ddqn_strict.toml", SHORT_PANDA + [f"replay.hindsight_horizon={horizon}"])
    trainer, hparams = build(cfg)
    state, _ = jax.jit(lambda key, hp: trainer.run_chunk(trainer.init(key, hp), hp))(jax.random.key(0), hparams)
    iterations = 1600 // 16
    stored = int(state.replay.win.size) + int(state.replay.lose.size)
    assert stored == 16 * iterations + 16 * (iterations - horizon + 1)
    # About one in `horizon` relabelled copies takes its own next state as the goal, a sure success
    # (146 expected of 1 456); the random policy's real successes are far fewer.
    assert int(state.replay.win.size) >= 16 * (iterations - horizon + 1) // (2 * horizon)
    # Every stored win is a transition that ends within the tolerance of its own target.
    wins = jax.tree.map(lambda x: x[:int(state.replay.win.size)], state.replay.win.data)
    env = trainer.env.env
    _, target = env.decode(wins.obs_t)
    assert float(jnp.max(jnp.linalg.norm(env.achieved_goal(wins.obs_t) - target, axis=-1))) <= 0.02 + 1e-6


def test_hindsight_refuses_what_it_cannot_relabel():
    with pytest.raises(ConfigError, match="replay.hindsight_horizon"):
        config.load("experiments/panda_ddqn_strict.toml", ["replay.hindsight_horizon=4", "replay.n_step=3"])
    with pytest.raises(ConfigError, match="replay.hindsight_horizon"):
        config.load("experiments/panda_ddqn_strict.toml", ["replay.hindsight_horizon=-1"])
    cfg = config.load("experiments/cartpole_dqn.toml", ["replay.hindsight_horizon=4"])
    with pytest.raises(ConfigError, match="no goal to relabel"):
        build(cfg)


def test_hindsight_off_leaves_the_replay_as_before():
    cfg = config.load("experiments/panda_ddqn_strict.toml", SHORT_PANDA)
    trainer, hparams = build(cfg)
    state = jax.eval_shape(trainer.init, jax.random.key(0), hparams)  # the initial state's structure
    assert state.inserts == ()  # no goal window
    assert isinstance(state.replay, replay.TwoBucket)
