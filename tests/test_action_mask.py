"""`dqn.action_mask`: epsilon-greedy among allowed actions, the DQN targets and losses with a
mask on hand-built arrays, the binding of the env's mask in `make_train` and its config errors,
a short masked Panda run whose greedy choices never leave the workspace, and export's refusal.
(The Panda's mask itself: tests/test_panda.py.)"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxrl_robots import config, explore, export
from jaxrl_robots.agents import HParams, hparams
from jaxrl_robots.agents.dqn import DQN, masked
from jaxrl_robots.config import AgentConfig, ConfigError, DQNConfig, ImitationConfig
from jaxrl_robots.replay import Transition
from jaxrl_robots.run import build

import helpers


def test_epsilon_greedy_picks_only_allowed_actions():
    """Row 0 forbids its best action 1, row 1 allows only action 2. Greedy (epsilon 0) takes the
    best allowed; exploring (epsilon 1) draws every allowed action about equally and no other."""
    q = jnp.asarray([[0.0, 5.0, 1.0, 0.5], [3.0, 2.0, -1.0, 0.0]])
    allowed = jnp.asarray([[True, False, True, True], [False, False, True, False]])
    greedy = explore.epsilon_greedy(jax.random.key(0), q, jnp.float32(0.0), allowed)
    np.testing.assert_array_equal(np.asarray(greedy), [2, 2])
    np.testing.assert_array_equal(np.asarray(explore.epsilon_greedy(jax.random.key(0), q, jnp.float32(0.0))), [1, 0])
    keys = jax.random.split(jax.random.key(1), 3000)
    draws = np.asarray(jax.vmap(lambda k: explore.epsilon_greedy(k, q, jnp.float32(1.0), allowed))(keys))
    assert set(draws[:, 1]) == {2}
    counts = np.bincount(draws[:, 0], minlength=4)
    assert counts[1] == 0 and np.all(np.abs(counts[[0, 2, 3]] / 3000 - 1 / 3) < 0.04)


def test_masked_puts_forbidden_actions_below_every_allowed_one():
    q = jnp.asarray([[1.0, 9.0, -3.0]])
    out = np.asarray(masked(q, jnp.asarray([[True, False, True]])))
    assert out[0, 1] == -np.inf and out[0, 0] == 1.0 and out[0, 2] == -3.0
    assert masked(q, None) is q


# hidden = (): Q(s) = s @ w + b, online Q(s) = s, target Q(s) = (2 s[1], 2 s[0]) (tests/test_dqn.py's).
ONLINE = [{"w": jnp.eye(2), "b": jnp.zeros((2,))}]
TARGET = [{"w": jnp.asarray([[0.0, 2.0], [2.0, 0.0]]), "b": jnp.zeros((2,))}]
ONES = jnp.ones((2,), jnp.float32)
# Observations carry a third feature the mask reads: 1 forbids action 1 (the network ignores it).
BATCH = Transition(
    obs_tm1=jnp.asarray([[3.0, 1.0, 0.0], [0.0, 2.0, 1.0]]),
    action=jnp.asarray([1, 0], jnp.int32),  # Q(s_tm1, a) = (1, 0)
    reward_t=jnp.asarray([0.5, 1.0]),
    # online Q(s_t) = (1, 3) and target Q(s_t) = (6, 2) on both rows; action 1 forbidden there.
    obs_t=jnp.asarray([[1.0, 3.0, 1.0], [1.0, 3.0, 1.0]]),
    discount_t=jnp.asarray([1.0, 1.0]),
)


def _forbid_action_1(obs: jax.Array) -> jax.Array:
    return jnp.stack([jnp.ones(obs.shape[:-1], bool), obs[..., 2] < 0.5], axis=-1)


def _agent(**changes) -> DQN:
    """A DQN with these options, each in the config section that declares it (`helpers.make_agent_of`)."""
    options = dict(obs_dim=3, num_actions=2, hidden=(), layer_norm=False, double=True, loss="mse", huber_delta=1.0,
                   max_grad_norm=0.0, target_update="hard", target_period=1000)
    options.update(changes)
    return helpers.make_agent_of(DQN, options, agent=AgentConfig, options=DQNConfig, imitation=ImitationConfig)


def _params(layer):  # the 2-feature weights above, the third feature's row 0
    return [{"w": jnp.concatenate([layer[0]["w"], jnp.zeros((1, 2))]), "b": layer[0]["b"]}]


def _hparams() -> HParams:
    """The default config's DQN hyper-parameters with these values, epsilon from 1 to 0.1 in 100 steps."""
    values = dict(lr=1e-2, gamma=0.5, tau=0.25, eps_start=1.0, eps_end=0.1, eps_decay_steps=100.0)
    return hparams(config.Config()).replace(**{k: jnp.asarray(v, jnp.float32) for k, v in values.items()})


@pytest.mark.parametrize(
    "double, mask, loss",
    [
        # Double, no mask: the online argmax at s_t is action 1, the target values it at 2: targets
        # 0.5 + 0.5 * 2 = 1.5 and 2; td (0.5, 2): 0.5 * (0.25 + 4) / 2 = 1.0625.
        (True, False, 1.0625),
        # Double, masked: action 1 is forbidden at s_t, so a' = 0 and the target values it at 6:
        # targets 3.5 and 4; td (2.5, 4): 0.5 * (6.25 + 16) / 2 = 5.5625.
        (True, True, 5.5625),
        # DQN, masked: max over the allowed action 0 alone, 6: the same 5.5625 (unmasked max 6 too).
        (False, True, 5.5625),
    ],
    ids=["double", "double-masked", "dqn-masked"],
)
def test_the_bootstrap_action_is_chosen_among_the_allowed_ones(double, mask, loss):
    agent = _agent(double=double, action_mask=_forbid_action_1 if mask else None)
    value, _ = jax.jit(agent.loss_fn)(_params(ONLINE), _params(TARGET), BATCH, _hparams(), ONES)
    np.testing.assert_allclose(float(value), loss, rtol=1e-6)


def test_advantage_gap_and_margin_loss_take_their_max_over_allowed_actions():
    """Row 1 (s_tm1 = (0, 2), action 1 forbidden) took action 0. Advantage learning (alpha 0.5):
    the target net gives (4, 0) there, gap 0 with the mask (4 below without). The margin loss
    toward action 0 with margin 1: max(0 + 0, -inf) - 0 = 0 with the mask, max(0, 2 + 1) - 0 = 3
    without. Row 0 is unmasked: gap of action 1 under target (2, 6): 0; margin toward 1: max(3 + 1, 1) - 1 = 3."""
    batch = dataclasses.replace(BATCH, discount_t=jnp.zeros((2,)))  # targets = rewards (0.5, 1)
    demo = jnp.asarray([1, 0], jnp.int32)
    # TD: Q(s_tm1, a) = (1, 0); masked targets (0.5 - 0.5 * 0, 1 - 0.5 * 0): td (-0.5, 1): 0.3125;
    # unmasked (0.5, 1 - 0.5 * 4): td (-0.5, -1): 0.3125 as well. Margin means: 1.5 and 3.
    for mask, margin_mean in ((True, 1.5), (False, 3.0)):
        agent = _agent(advantage_alpha=0.5, margin_weight=1.0, margin=1.0,
                       action_mask=_forbid_action_1 if mask else None)
        value, abs_td = jax.jit(agent.loss_fn)(_params(ONLINE), _params(TARGET), batch, _hparams(), ONES, demo)
        np.testing.assert_allclose(float(value), 0.3125 + margin_mean, rtol=1e-6)
        np.testing.assert_allclose(np.asarray(abs_td), [0.5, 1.0], rtol=1e-6)


def test_masked_gradients_are_finite():
    agent = _agent(margin_weight=1.0, margin=1.0, advantage_alpha=0.5, action_mask=_forbid_action_1)
    grads = jax.grad(lambda p: agent.loss_fn(p, _params(TARGET), BATCH, _hparams(), ONES,
                                             jnp.asarray([1, 0], jnp.int32))[0])(_params(ONLINE))
    assert all(np.all(np.isfinite(np.asarray(g))) for g in jax.tree.leaves(grads))


# ---- config and binding ----------------------------------------------------------------------


@pytest.mark.parametrize(("other", "allowed"), [
    ("agent.algo=ddpg", 'false unless agent.algo = "dqn"'),
    ("agent.obs_features=4", "false when agent.obs_features is set"),
])
def test_action_mask_needs_a_q_learner_that_reads_the_whole_observation(other, allowed):
    with pytest.raises(ConfigError, match=r"^dqn.action_mask = true: must be ") as err:
        config.load(None, [other, "dqn.action_mask=true"])
    assert allowed in str(err.value)
    assert config.load(None, ["dqn.action_mask=true"]).dqn.action_mask is True


def test_action_mask_without_an_env_mask_is_a_config_error():
    cfg = config.load("experiments/cartpole_dqn.toml", ["dqn.action_mask=true"])
    with pytest.raises(ConfigError, match=r"^dqn.action_mask = true: env 'cartpole' has no action_mask"):
        build(cfg)


def test_a_masked_panda_run_never_chooses_to_leave_the_workspace(tmp_path):
    """A short run of the margin experiment with the mask bound in (64 envs, 4 800 env steps), then
    greedy and exploring choices on 512 poses within 1.5 steps of the limits: none forbidden, while
    the same network unmasked picks a forbidden action on some of them (so the check can fail)."""
    overrides = ["dqn.action_mask=true", "train.num_envs=64", "replay.capacity=8192", "replay.win_capacity=2048",
                 "train.chunk_env_steps=4800", "train.total_env_steps=4800", "train.learning_starts=640",
                 "train.eval_envs=2", "explore.eps_decay_steps=4800"]
    cfg = config.load("experiments/panda_ddqn_her_margin.toml", overrides)
    trainer, hparams = build(cfg)
    env = trainer.env.env
    assert trainer.agent.action_mask == env.action_mask

    limit, omega = np.deg2rad(env.config.workspace_deg), np.deg2rad(env.config.omega_deg)
    near = jax.random.uniform(jax.random.key(5), (512, 7), minval=limit - 1.5 * omega, maxval=limit)
    poses = (near * jnp.sign(jax.random.normal(jax.random.key(6), (512, 7)))).at[:, 6].set(0.0)

    def run(key):
        state, _ = trainer.train(key, hparams)
        obs = jax.vmap(lambda p: env._start(jax.random.key(0), p))(poses).obs
        greedy = trainer.greedy_policy(state.agent, obs)
        exploring = trainer.agent.act(state.agent, jax.random.key(7), obs, jnp.int32(0), hparams)  # epsilon 1
        unmasked = jnp.argmax(trainer.agent.q_values(state.agent.params, obs), axis=-1)
        return env.action_mask(obs), greedy, exploring, unmasked

    allowed, greedy, exploring, unmasked = (np.asarray(x) for x in jax.jit(run)(jax.random.key(0)))
    rows = np.arange(512)
    assert allowed[rows, greedy].all() and allowed[rows, exploring].all()
    assert not allowed[rows, unmasked].all()


def test_export_refuses_a_masked_agent(tmp_path):
    cfg = config.load("experiments/panda_ddqn_her_margin.toml", ["dqn.action_mask=true"])
    trainer, _ = build(cfg)
    params = trainer.agent.init(jax.random.key(0)).params
    with pytest.raises(export.ExportError, match=r"^dqn.action_mask = true: the exported runtime"):
        export.export_policy(tmp_path / "p.npz", cfg, trainer.env, trainer.agent, params)
    assert not (tmp_path / "p.npz").exists()
