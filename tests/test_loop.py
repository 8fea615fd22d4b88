"""The loop's records, without training: the replay record `make_replay` picks, the exploration
objects (their key counts, OU's and the sinusoid's episode ends), the one key-drawing rule, and
`make_train`'s one-line errors for what an env or agent lacks (`protocols`)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from toy_env import PointLine, PointLineConfig

import envs_mjx
from envs_mjx.core import AutoReset
from jaxrl_robots import config, explore, hooks, protocols, replay
from jaxrl_robots.agents import make_agent
from jaxrl_robots.config import ConfigError
from jaxrl_robots.loop import draw_keys, make_train
from jaxrl_robots.replay import Transition


def _transitions(rewards) -> Transition:
    """A batch (leaves (N, ...)) whose row i has obs (i, i) and action i."""
    ids = np.arange(len(rewards), dtype=np.float32)
    obs = jnp.asarray(np.stack([ids, ids], axis=-1))
    return Transition(obs_tm1=obs, action=jnp.asarray(ids.astype(np.int32)), reward_t=jnp.asarray(rewards, jnp.float32),
                      obs_t=obs, discount_t=jnp.ones(len(rewards), jnp.float32))


EXAMPLE = jax.tree.map(lambda x: x[0], _transitions([0.0]))


def _cfg(*overrides: str) -> config.Config:
    return config.load(None, ["env.name=cartpole", "replay.batch_size=4", "replay.capacity=8",
                              "replay.win_capacity=8", *overrides])


# ---- the replay record ------------------------------------------------------------------------


@pytest.mark.parametrize("kind, buffer_type", [("uniform", replay.Buffer), ("two_bucket", replay.TwoBucket),
                                               ("prioritized", replay.Prioritized)])
def test_make_replay_picks_the_kind_once_and_its_functions_fit_its_buffer(kind, buffer_type):
    r = replay.make_replay(_cfg(f"replay.kind={kind}"))
    buffer = r.init(EXAMPLE)
    assert isinstance(buffer, buffer_type)
    assert not bool(r.can_sample(buffer))
    buffer = r.add(buffer, _transitions([0.0, 1.0, 0.0]), jnp.asarray([True, True, False]))
    assert not bool(r.can_sample(buffer))  # 2 stored, a batch is 4
    buffer = r.add(buffer, _transitions([1.0, 0.0]), None)
    assert bool(r.can_sample(buffer))
    batch, indices, weights = r.sample(buffer, jax.random.key(0), jnp.int32(0))
    assert batch.obs_tm1.shape == (4, 2) and indices.shape == (4,) and weights.shape == (4,)
    updated = r.update_priorities(buffer, indices, jnp.full((4,), 3.0))
    if kind == "prioritized":
        assert float(updated.max_priority) == pytest.approx(3.0 + 1e-6)
    else:  # uniform sampling: no slots, unit weights, nothing to re-prioritise
        assert updated is buffer
        np.testing.assert_array_equal(np.asarray(indices), 0)
        np.testing.assert_array_equal(np.asarray(weights), 1.0)


def test_prioritized_record_anneals_beta_over_the_run():
    # beta from 0.4 at step 0 to 1 at total_env_steps: the weights flatten less at the start.
    r = replay.make_replay(_cfg("replay.kind=prioritized", "train.total_env_steps=1024", "train.chunk_env_steps=1024"))
    buffer = r.add(r.init(EXAMPLE), _transitions([0.0, 0.0, 0.0, 0.0]), None)
    buffer = r.update_priorities(buffer, jnp.arange(4), jnp.asarray([1.0, 2.0, 4.0, 8.0]))
    _, _, early = r.sample(buffer, jax.random.key(1), jnp.int32(0))
    _, _, late = r.sample(buffer, jax.random.key(1), jnp.int32(1024))
    assert float(jnp.min(late)) < float(jnp.min(early)) < 1.0


# ---- keys -------------------------------------------------------------------------------------


def test_draw_keys_splits_one_plus_count_and_not_at_all_for_none():
    key = jax.random.key(5)
    same, drawn = draw_keys(key, 0)
    assert drawn == () and same is key
    moved, (first, second) = draw_keys(key, 2)
    want = jax.random.split(key, 3)
    for got, expected in zip((moved, first, second), want, strict=True):
        np.testing.assert_array_equal(jax.random.key_data(got), jax.random.key_data(expected))
    _, padded = draw_keys(key, 1, 2)
    assert len(padded) == 2 and padded[1] is None


@pytest.mark.parametrize("overrides, kind, init_keys, step_keys", [
    (["agent.algo=dqn"], explore.EpsilonGreedy, 0, 1),
    (["agent.algo=td3"], explore.GaussianNoise, 0, 1),
    (["agent.algo=td3", "explore.noise=ou"], explore.OUNoise, 0, 1),
    (["agent.algo=ddpg", "explore.noise=sinusoid"], explore.Sinusoid, 1, 2),
])
def test_make_exploration_picks_the_kind_and_its_key_counts(overrides, kind, init_keys, step_keys):
    exploration = explore.make_exploration(config.load(None, overrides))
    assert type(exploration) is kind
    assert (exploration.init_keys, exploration.keys_per_step) == (init_keys, step_keys)


# ---- exploration objects ---------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class NoiseEcho:
    """An agent stub whose act returns the noise it was given (zeros for its own draw)."""

    def act(self, state, key, obs, env_steps, hparams, noise=None):
        return jnp.zeros((obs.shape[0], 1)) if noise is None else noise


@dataclasses.dataclass(frozen=True)
class HP:
    noise_std: float = 0.5


def test_ou_carries_its_noise_and_restarts_at_zero_where_an_episode_ended():
    ou = explore.OUNoise(theta=0.15)
    state = ou.init(None, 3, (1,))
    assert state.shape == (3, 1) and not np.any(np.asarray(state))
    obs = jnp.zeros((3, 2))
    action, state = ou.act(NoiseEcho(), None, jax.random.key(0), obs, jnp.int32(0), HP(), state)
    np.testing.assert_array_equal(np.asarray(action), np.asarray(state))  # the action took the new state
    assert np.all(np.asarray(state) != 0)
    ended = ou.on_episode_end(state, None, jnp.asarray([False, True, False]))
    np.testing.assert_array_equal(np.asarray(ended[1]), 0.0)
    np.testing.assert_array_equal(np.asarray(ended)[[0, 2]], np.asarray(state)[[0, 2]])


def test_sinusoid_keeps_its_draws_in_an_episode_and_redraws_where_one_ended():
    sinusoid = explore.Sinusoid(dt=0.1, p_min=0.25, decay_episodes=4)
    state = sinusoid.init(jax.random.key(0), 3, (2,))
    _, kept = sinusoid.act(NoiseEcho(), None, jax.random.key(1), jnp.zeros((3, 2)), jnp.int32(0), HP(), state)
    assert kept is state  # acting does not change the episode's draws
    done = jnp.asarray([True, False, False])
    after = sinusoid.on_episode_end(state, jax.random.key(2), done)
    assert int(after.episodes) == 1
    np.testing.assert_array_equal(np.asarray(after.steps), [0, 1, 1])
    assert float(after.amplitude[0]) != float(state.amplitude[0])
    np.testing.assert_array_equal(np.asarray(after.phase[1:]), np.asarray(state.phase[1:]))


def test_the_agents_own_exploration_has_no_state():
    gaussian = explore.GaussianNoise()
    assert gaussian.init(None, 3, (1,)) is None
    action, state = gaussian.act(NoiseEcho(), None, jax.random.key(0), jnp.zeros((3, 2)), jnp.int32(0), HP(), None)
    assert state is None and action.shape == (3, 1)
    assert gaussian.on_episode_end(None, None, jnp.ones(3, bool)) is None


# ---- protocols and make_train's errors ---------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class MaskedLine(PointLine):
    """PointLine with an action mask that forbids "stay"."""

    def action_mask(self, obs):
        return jnp.broadcast_to(jnp.asarray([True, False, True]), obs.shape[:-1] + (3,))


def _build(env, *overrides: str):
    cfg = config.load(None, ["env.name=point_line", *overrides])
    agent, _ = make_agent(cfg, env.spec)
    return make_train(env, agent, cfg)


def test_find_env_looks_through_wrappers_for_the_whole_protocol():
    env = MaskedLine()
    assert protocols.find_env(AutoReset(env), protocols.MaskedEnv) is env
    assert protocols.find_env(AutoReset(PointLine()), protocols.MaskedEnv) is None
    assert protocols.find_env(AutoReset(env), protocols.GoalEnv) is None


@pytest.mark.parametrize("overrides, message", [
    (["imitation.steps=10"], "imitation.steps = 10: env 'point_line' has no teacher (demonstration_policy); "
                             "set imitation.steps = 0"),
    (["imitation.margin_weight=1.0"], "imitation.margin_weight = 1.0: env 'point_line' has no teacher "
                                      "(demonstration_policy); set imitation.margin_weight = 0"),
    (["replay.hindsight_horizon=4"], "replay.hindsight_horizon = 4: env 'point_line' has no goal to relabel "
                                     "(achieved_goal and relabel); set replay.hindsight_horizon = 0"),
    (["dqn.action_mask=true"], "dqn.action_mask = true: env 'point_line' has no action_mask(obs); "
                                 "set dqn.action_mask = false"),
])
def test_make_train_names_the_env_method_a_setting_needs_in_one_line(overrides, message):
    with pytest.raises(ConfigError) as err:
        _build(PointLine(), *overrides)
    assert str(err.value) == message


def test_make_train_binds_the_envs_mask_and_sets_up_only_the_asked_hooks():
    env = MaskedLine()
    trainer = _build(env, "dqn.action_mask=true", "replay.n_step=3")
    assert trainer.agent.action_mask == env.action_mask
    assert len(trainer.hooks.on_insert) == 1 and trainer.hooks.on_insert[0].keys == 0
    assert trainer.hooks.on_init == () and trainer.hooks.observe is hooks.as_observed
    plain = _build(PointLine())
    assert plain.hooks == hooks.Hooks() and plain.agent.action_mask is None


@dataclasses.dataclass(frozen=True)
class BareAgent:
    """An agent with only what the loop always needs: no restrict_obs, no act(..., noise)."""

    obs_dim: int = 2
    policy_field = "params"

    def init(self, key):
        return {"params": jnp.zeros(())}

    def act(self, state, key, obs, env_steps, hparams):
        return jnp.zeros(obs.shape[:1], jnp.int32)

    def greedy(self, state, obs):
        return jnp.zeros(obs.shape[:1], jnp.int32)

    def update(self, state, key, batch, hparams, weights):
        return state, {"loss": jnp.zeros(()), "errors": jnp.zeros(batch.reward_t.shape)}


def test_the_in_run_check_runs_on_the_check_env_and_refuses_one_of_another_spec():
    cfg = config.load(None, ["env.name=point_line", "train.eval_envs=16", "train.eval_episodes=1"])
    agent = BareAgent()  # always "left": from a cell right of the goal it arrives, else the time limit ends it
    train_env, check_env = PointLine(), PointLine(PointLineConfig(max_steps=2))
    key = jax.random.key(0)
    trained_on = make_train(train_env, agent, cfg).evaluate(agent.init(key), key)
    trainer = make_train(train_env, agent, cfg, check_env)
    assert trainer.env.env is train_env and trainer.check_env.env is check_env  # training keeps its env
    checked_on = trainer.evaluate(agent.init(key), key)
    assert float(trained_on.length_sum) > 2 * 16 and float(trained_on.mean_length) > 2  # episodes past step 2
    assert float(checked_on.mean_length) <= 2 and float(checked_on.episodes) == 16  # every one cut at 2
    with pytest.raises(ConfigError, match=r"^env\.check_params = \{\}: must keep the training env's observation"):
        make_train(train_env, agent, cfg, envs_mjx.make("cartpole"))


def test_a_check_env_under_the_training_envs_action_mask_is_refused():
    cfg = config.load(None, ["env.name=point_line", "dqn.action_mask=true", "env.check_params.max_steps=2"])
    agent, _ = make_agent(cfg, MaskedLine().spec)
    with pytest.raises(ConfigError, match=r"^env\.check_params = \{'max_steps': 2\}: the check would act under"):
        make_train(MaskedLine(), agent, cfg, MaskedLine(PointLineConfig(max_steps=2)))


@pytest.mark.parametrize("overrides, message", [
    (["agent.obs_features=1"], "agent.obs_features = 1: agent 'dqn' has no restrict_obs(state, visible); "
                               "set agent.obs_features = 0"),
    (["agent.algo=ddpg", "explore.noise=ou"], 'explore.noise = "ou": agent \'ddpg\' has no act(..., noise) taking '
                                              'the loop\'s action noise; set explore.noise = "gaussian"'),
])
def test_make_train_names_the_agent_method_a_setting_needs_in_one_line(overrides, message):
    cfg = config.load(None, ["env.name=point_line", *overrides])
    with pytest.raises(ConfigError) as err:
        make_train(PointLine(), BareAgent(), cfg)
    assert str(err.value) == message
    assert protocols.offers(BareAgent(), protocols.Agent)
