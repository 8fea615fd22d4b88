"""DQN, Double DQN and C51: targets and losses on tiny hand-built arrays, the C51 projection
against a plain loop of Algorithm 1, the loss of the agent on a
linear Q with hand-set weights, the gradient update, target updates, and `make_dqn`'s checks.

Expected values are worked out in the comments; the Double DQN cases make the online argmax and
the target max point at different actions, so taking the wrong one changes the answer.
"""

from __future__ import annotations

import dataclasses
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from envs_mjx.core import Box, Discrete, EnvSpec
from jaxrl_robots import config
from jaxrl_robots.agents import HParams, hparams, make_agent
from jaxrl_robots.agents.dqn import (
    DQN,
    action_gap,
    categorical_projection,
    double_q_learning_target,
    large_margin_loss,
    make_dqn,
    q_learning_target,
    td_loss,
)
from jaxrl_robots.config import AgentConfig, ConfigError, DQNConfig, ImitationConfig
from jaxrl_robots.replay import Transition

import helpers


def _hparams(lr: float = 1e-2, gamma: float = 0.5, tau: float = 0.25) -> HParams:
    """The default config's DQN hyper-parameters with these values, epsilon from 1 to 0.1 in 100 steps."""
    values = dict(lr=lr, gamma=gamma, tau=tau, eps_start=1.0, eps_end=0.1, eps_decay_steps=100.0)
    return hparams(config.Config()).replace(**{k: jnp.asarray(v, jnp.float32) for k, v in values.items()})


def _agent(**changes) -> DQN:
    """A DQN with these options, each in the config section that declares it (`helpers.make_agent_of`)."""
    options = dict(obs_dim=2, num_actions=2, hidden=(), layer_norm=False, double=False, loss="mse", huber_delta=1.0,
                   max_grad_norm=0.0, target_update="hard", target_period=1000)
    options.update(changes)
    return helpers.make_agent_of(DQN, options, agent=AgentConfig, options=DQNConfig, imitation=ImitationConfig)


# ---- targets -------------------------------------------------------------------------------

# Three rows, three actions. Online argmax and target max disagree on rows 0 and 1.
Q_T_TARGET = jnp.asarray([[1.0, 4.0, 2.0], [0.5, -1.0, 3.0], [2.0, 6.0, 1.0]])
Q_T_ONLINE = jnp.asarray([[9.0, 0.0, 1.0], [0.0, 5.0, 1.0], [0.0, 7.0, 0.0]])
R_T = jnp.asarray([1.0, -0.5, 2.0])
DISCOUNT_T = jnp.asarray([1.0, 1.0, 0.0])  # row 2 is terminal
GAMMA = jnp.float32(0.9)


def test_q_learning_target_is_reward_plus_discounted_target_max():
    # row 0: 1 + 0.9 * max(1, 4, 2) = 4.6; row 1: -0.5 + 0.9 * 3 = 2.2; row 2 terminal: 2.
    target = q_learning_target(Q_T_TARGET, R_T, DISCOUNT_T, GAMMA)
    np.testing.assert_allclose(np.asarray(target), [4.6, 2.2, 2.0], rtol=1e-6)


def test_double_q_learning_target_values_the_online_argmax_with_the_target_net():
    # Online argmax: row 0 -> action 0, row 1 -> action 1, row 2 -> action 1.
    # row 0: 1 + 0.9 * Q_target[0, 0] = 1 + 0.9 * 1 = 1.9   (the target max would give 4.6)
    # row 1: -0.5 + 0.9 * Q_target[1, 1] = -0.5 - 0.9 = -1.4 (the target max would give 2.2)
    # row 2: terminal, 2 (Q_target[2, 1] = 6 would add 5.4 if the discount were ignored)
    target = double_q_learning_target(Q_T_TARGET, Q_T_ONLINE, R_T, DISCOUNT_T, GAMMA)
    np.testing.assert_allclose(np.asarray(target), [1.9, -1.4, 2.0], rtol=1e-6)


def test_targets_are_the_reward_on_terminal_rows():
    discount = jnp.zeros((3,))
    for target in (
        q_learning_target(Q_T_TARGET, R_T, discount, GAMMA),
        double_q_learning_target(Q_T_TARGET, Q_T_ONLINE, R_T, discount, GAMMA),
    ):
        np.testing.assert_array_equal(np.asarray(target), np.asarray(R_T))


# ---- losses --------------------------------------------------------------------------------

TD = jnp.asarray([0.5, -2.0, 3.0])


def test_td_loss_mse_is_half_square():
    np.testing.assert_allclose(np.asarray(td_loss(TD, "mse", 1.0)), [0.125, 2.0, 4.5], rtol=1e-6)


def test_td_loss_huber_is_quadratic_inside_delta_and_linear_outside():
    # delta 1: 0.5 * 0.25 = 0.125; 0.5 + 1 * (2 - 1) = 1.5; 0.5 + 1 * (3 - 1) = 2.5
    np.testing.assert_allclose(np.asarray(td_loss(TD, "huber", 1.0)), [0.125, 1.5, 2.5], rtol=1e-6)
    # delta 2: 0.125; |td| = 2 sits on the boundary: 0.5 * 4 = 2; 0.5 * 4 + 2 * (3 - 2) = 4
    np.testing.assert_allclose(np.asarray(td_loss(TD, "huber", 2.0)), [0.125, 2.0, 4.0], rtol=1e-6)
    # delta above every |td|: equal to the squared loss.
    np.testing.assert_allclose(np.asarray(td_loss(TD, "huber", 10.0)), np.asarray(td_loss(TD, "mse", 1.0)), rtol=1e-6)


# ---- the agent's loss on a linear Q with hand-set weights -----------------------------------

# hidden = (): Q(s) = s @ w + b. Online: identity, Q(s) = s. Target: swap and double,
# Q_target(s) = (2 s[1], 2 s[0]).
ONLINE = [{"w": jnp.eye(2), "b": jnp.zeros((2,))}]
TARGET = [{"w": jnp.asarray([[0.0, 2.0], [2.0, 0.0]]), "b": jnp.zeros((2,))}]
BATCH = Transition(
    obs_tm1=jnp.asarray([[3.0, 1.0], [0.0, 2.0]]),
    action=jnp.asarray([1, 0], jnp.int32),  # Q(s_tm1, a) = [1, 0]
    reward_t=jnp.asarray([0.5, 1.0]),
    # row 0: online Q = (1, 0.5) -> argmax 0; target Q = (1, 2) -> max 2 at action 1.
    # row 1: terminal; its next state (target Q = (10, 10)) must not count.
    obs_t=jnp.asarray([[1.0, 0.5], [5.0, 5.0]]),
    discount_t=jnp.asarray([1.0, 0.0]),
)
ONES = jnp.ones((2,), jnp.float32)


@pytest.mark.parametrize(
    "double, loss, mean_abs_td",
    [
        # DQN: targets 0.5 + 0.5 * 2 = 1.5 and 1; td = (0.5, 1); 0.5 * (0.25 + 1) / 2 = 0.3125.
        (False, 0.3125, 0.75),
        # Double: targets 0.5 + 0.5 * Q_target(s, 0) = 0.5 + 0.5 * 1 = 1 and 1; td = (0, 1): 0.25.
        (True, 0.25, 0.5),
    ],
    ids=["dqn", "double"],
)
def test_loss_fn_on_hand_set_linear_q(double, loss, mean_abs_td):
    agent = _agent(double=double)
    value, abs_td = jax.jit(agent.loss_fn)(ONLINE, TARGET, BATCH, _hparams(gamma=0.5), ONES)
    np.testing.assert_allclose(float(value), loss, rtol=1e-6)
    np.testing.assert_allclose(float(jnp.mean(abs_td)), mean_abs_td, rtol=1e-6)


def test_action_gap_is_the_distance_below_the_best_action():
    np.testing.assert_allclose(np.asarray(action_gap(Q_T_TARGET, jnp.asarray([1, 0, 2]))), [0.0, 2.5, 5.0])


@pytest.mark.parametrize("alpha, loss", [(0.0, 0.8125), (0.25, 2.5625)], ids=["off", "advantage"])
def test_advantage_learning_lowers_the_target_by_alpha_times_the_target_nets_gap(alpha, loss):
    # Actions (0, 1): Q(s_tm1, a) = (3, 2). The DQN targets stay 1.5 and 1 (above). The target net
    # at s_tm1 gives (2, 6) and (4, 0), so both taken actions sit 4 below its best: with alpha 0.25
    # the targets are 1.5 - 1 = 0.5 and 1 - 1 = 0. td (-2.5, -2): 0.5 * (6.25 + 4) / 2 = 2.5625;
    # without, td (-1.5, -1): 0.8125.
    batch = dataclasses.replace(BATCH, action=jnp.asarray([0, 1], jnp.int32))
    agent = _agent(advantage_alpha=alpha)
    value, _ = jax.jit(agent.loss_fn)(ONLINE, TARGET, batch, _hparams(gamma=0.5), ONES)
    np.testing.assert_allclose(float(value), loss, rtol=1e-6)


def test_loss_fn_weights_each_transition():
    # DQN per-transition losses 0.5 * (0.25, 1) = (0.125, 0.5); weights (1, 0.5): mean(0.125, 0.25).
    agent = _agent()
    value, abs_td = jax.jit(agent.loss_fn)(ONLINE, TARGET, BATCH, _hparams(gamma=0.5), jnp.asarray([1.0, 0.5]))
    np.testing.assert_allclose(float(value), 0.1875, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(abs_td), [0.5, 1.0], rtol=1e-6)


def test_loss_fn_uses_the_configured_huber_delta():
    # DQN td = (0.5, 1) with delta 0.5: 0.5 * 0.25 = 0.125; 0.125 + 0.5 * 0.5 = 0.375 -> mean 0.25.
    agent = _agent(loss="huber", huber_delta=0.5)
    value, _ = jax.jit(agent.loss_fn)(ONLINE, TARGET, BATCH, _hparams(gamma=0.5), ONES)
    np.testing.assert_allclose(float(value), 0.25, rtol=1e-6)


@pytest.mark.parametrize("double", [False, True], ids=["dqn", "double"])
def test_loss_gradient_is_the_semi_gradient(double):
    """With target params equal to the online ones, the gradient still treats the target as fixed.

    For Q(s, a) = s @ w[:, a] + b[a] and loss mean_i 0.5 td_i^2, the semi-gradient is
    dL/dw[:, a] = -mean_i [a_i = a] td_i s_i and dL/db[a] = -mean_i [a_i = a] td_i.
    With reward 1.5 on row 0 and the online Q at obs_t = (1, 0.5), both rules bootstrap from
    max = argmax-value = 1: targets 1.5 + 0.5 * 1 = 2 and 1 (terminal), and
    td = (2 - Q(s0, 1), 1 - Q(s1, 0)) = (1, 1). The non-terminal row has td != 0, so a gradient
    through the target would add -0.5 td_0 obs_t[0] to dL/dw[:, 0].
    """
    agent = _agent(double=double)
    batch = dataclasses.replace(BATCH, reward_t=jnp.asarray([1.5, 1.0]))
    grads = jax.jit(jax.grad(lambda p: agent.loss_fn(p, p, batch, _hparams(gamma=0.5), ONES)[0]))(ONLINE)
    td = np.asarray([1.0, 1.0])
    obs = np.asarray(BATCH.obs_tm1)
    action = np.asarray(BATCH.action)
    expected_w = np.zeros((2, 2))
    expected_b = np.zeros(2)
    for i in range(2):
        expected_w[:, action[i]] -= td[i] * obs[i] / 2
        expected_b[action[i]] -= td[i] / 2
    np.testing.assert_allclose(np.asarray(grads[0]["w"]), expected_w, atol=1e-6)
    np.testing.assert_allclose(np.asarray(grads[0]["b"]), expected_b, atol=1e-6)


# ---- the large-margin loss toward a teacher (DQfD) -------------------------------------------


def test_large_margin_loss_is_zero_only_once_the_teachers_action_leads_by_the_margin():
    # margin 0.05. Row 0: teacher 0 leads action 1 by 0.02 < 0.05: max(1, 0.98 + 0.05, 0.5 + 0.05) - 1
    # = 0.03. Row 1: teacher 2, 0.5 below the best: max(1.05, 1.03, 0.5) - 0.5 = 0.55. Row 2:
    # teacher 0 leads by 0.1 >= 0.05: max(1, 0.95) - 1 = 0.
    q = jnp.asarray([[1.0, 0.98, 0.5], [1.0, 0.98, 0.5], [1.0, 0.9, 0.0]])
    loss = large_margin_loss(q, jnp.asarray([0, 2, 0]), 0.05)
    np.testing.assert_allclose(np.asarray(loss), [0.03, 0.55, 0.0], atol=1e-6)


def test_loss_fn_adds_margin_weight_times_the_mean_large_margin_loss():
    # Online Q(s_tm1) = s_tm1 = (3, 1) and (0, 2) (above); teachers (1, 1), margin 0.5:
    # row 0 max(3.5, 1) - 1 = 2.5, row 1 max(0.5, 2) - 2 = 0; mean 1.25, times weight 2 on top of
    # the DQN loss 0.3125. Without a teacher's action the loss is the TD loss alone.
    agent = _agent(margin_weight=2.0, margin=0.5)
    demo = jnp.asarray([1, 1], jnp.int32)
    with_demo, abs_td = jax.jit(agent.loss_fn)(ONLINE, TARGET, BATCH, _hparams(gamma=0.5), ONES, demo)
    without, _ = jax.jit(agent.loss_fn)(ONLINE, TARGET, BATCH, _hparams(gamma=0.5), ONES)
    np.testing.assert_allclose(float(with_demo), 0.3125 + 2.0 * 1.25, rtol=1e-6)
    np.testing.assert_allclose(float(without), 0.3125, rtol=1e-6)
    np.testing.assert_allclose(float(jnp.mean(abs_td)), 0.75, rtol=1e-6)  # priorities stay the TD errors


def test_updates_with_the_teachers_actions_make_them_greedy():
    """200 updates on one batch, the teacher taking the action of the largest observation feature
    (unrelated to the batch's actions and rewards): with the margin loss the greedy action is the
    teacher's on every row (16 hidden units: 31 of 32); with the TD loss alone measured 4 of 32,
    against 1 in 3 by chance."""
    batch = _random_batch(jax.random.key(1))
    demo = jnp.argmax(batch.obs_tm1, axis=-1).astype(jnp.int32)
    hp = _hparams(lr=1e-2, gamma=0.9)

    def greedy_after(agent, demo_action):
        def body(_, state):
            return agent.update(state, jax.random.key(2), batch, hp, demo_action=demo_action)[0]

        state = jax.lax.fori_loop(0, 200, body, agent.init(jax.random.key(0)))
        return agent.greedy(state, batch.obs_tm1)

    agent = _mlp_agent(margin_weight=1.0, margin=0.5, hidden=(64,))
    taught, untaught = jax.jit(lambda d: (greedy_after(agent, d), greedy_after(agent, None)))(demo)
    assert np.array_equal(np.asarray(taught), np.asarray(demo))
    assert np.mean(np.asarray(untaught) == np.asarray(demo)) < 0.6


# ---- updates -------------------------------------------------------------------------------


@jax.jit
def _random_batch(key: jax.Array) -> Transition:
    batch_size, obs_dim, num_actions = 32, 3, 3
    keys = jax.random.split(key, 5)
    return Transition(
        obs_tm1=jax.random.normal(keys[0], (batch_size, obs_dim)),
        action=jax.random.randint(keys[1], (batch_size,), 0, num_actions, jnp.int32),
        reward_t=jax.random.normal(keys[2], (batch_size,)),
        obs_t=jax.random.normal(keys[3], (batch_size, obs_dim)),
        discount_t=(jax.random.uniform(keys[4], (batch_size,)) > 0.3).astype(jnp.float32),
    )


def _mlp_agent(**changes) -> DQN:
    return _agent(**{"obs_dim": 3, "num_actions": 3, "hidden": (16,), "loss": "huber", "max_grad_norm": 10.0,
                     **changes})


def test_update_decreases_the_loss_on_a_fixed_batch():
    agent = _mlp_agent()  # DQN rule and target_period 1000: a fixed regression target here
    batch = _random_batch(jax.random.key(1))
    hp = _hparams(lr=1e-2, gamma=0.9)
    update = jax.jit(agent.update)
    state = jax.jit(agent.init)(jax.random.key(0))
    losses = []
    for _ in range(50):
        state, info = update(state, jax.random.key(2), batch, hp)
        losses.append(float(info["loss"]))
    assert int(state.updates) == 50 and int(state.opt_state.count) == 50
    assert losses[-1] < 0.5 * losses[0], losses
    # Adam at a small step size on a fixed regression target: no step may go far uphill.
    assert all(b < a * 1.05 for a, b in itertools.pairwise(losses)), losses


def test_hard_target_copy_happens_exactly_at_target_period_multiples():
    period = 3
    agent = _mlp_agent(target_period=period)
    batch = _random_batch(jax.random.key(1))
    update = jax.jit(agent.update)
    state = jax.jit(agent.init)(jax.random.key(0))
    history = [state.params]  # history[k] = online params after k updates
    for k in range(1, 8):
        state, _ = update(state, jax.random.key(2), batch, _hparams())
        history.append(state.params)
        last_copy = period * (k // period)  # 0 = the initial copy made by init
        for got, want in zip(jax.tree.leaves(state.target_params), jax.tree.leaves(history[last_copy]), strict=True):
            np.testing.assert_array_equal(np.asarray(got), np.asarray(want), err_msg=f"after update {k}")
        differs = any(
            not np.array_equal(np.asarray(t), np.asarray(p))
            for t, p in zip(jax.tree.leaves(state.target_params), jax.tree.leaves(state.params), strict=True)
        )
        assert differs == (k % period != 0), k


def test_soft_target_update_averages_towards_the_new_params():
    agent = _mlp_agent(target_update="soft")
    batch = _random_batch(jax.random.key(1))
    state = jax.jit(agent.init)(jax.random.key(0))
    update = jax.jit(agent.update)
    first, _ = update(state, jax.random.key(2), batch, _hparams(tau=0.25))
    second, _ = update(first, jax.random.key(2), batch, _hparams(tau=0.25))
    leaves = (first.target_params, second.params, second.target_params)
    for old, new, got in zip(*map(jax.tree.leaves, leaves), strict=True):
        np.testing.assert_allclose(np.asarray(got), 0.75 * np.asarray(old) + 0.25 * np.asarray(new), rtol=1e-6)


# ---- make_dqn ------------------------------------------------------------------------------


def test_make_dqn_refuses_a_box_action_space_naming_agent_algo():
    cfg = config.load(None, [])
    spec = EnvSpec(obs_shape=(4,), action=Box(low=(-1.0, -1.0), high=(1.0, 1.0)), max_steps=10)
    with pytest.raises(ConfigError, match=r"agent\.algo"):
        make_dqn(cfg, spec)
    with pytest.raises(ConfigError, match=r"agent\.algo"):
        make_agent(cfg, spec)


def test_make_dqn_binds_the_spec_and_the_agent_config():
    overrides = ["agent.hidden=[8, 4]", "dqn.double=false", "agent.loss=mse", "agent.target_period=7",
                 "dqn.advantage_alpha=0.5", "imitation.margin_weight=2.0", "imitation.margin=0.1"]
    cfg = config.load(None, overrides)
    agent = make_dqn(cfg, EnvSpec(obs_shape=(5,), action=Discrete(3), max_steps=10))
    assert (agent.obs_dim, agent.num_actions, agent.agent.hidden) == (5, 3, (8, 4))
    assert (agent.options.double, agent.agent.loss, agent.agent.target_period, agent.options.advantage_alpha) == (
        False, "mse", 7, 0.5)
    assert (agent.imitation.margin_weight, agent.imitation.margin) == (2.0, 0.1)
    assert (agent.agent, agent.options, agent.imitation) == (cfg.agent, cfg.dqn, cfg.imitation)
    q = jax.eval_shape(lambda key: agent.q_values(agent.init(key).params, jnp.zeros((6, 5))), jax.random.key(0))
    assert q.shape == (6, 3)


# ---- C51 ------------------------------------------------------------------------------------

def project_reference(atoms: np.ndarray, probs: np.ndarray, v_min: float, v_max: float, k: int) -> np.ndarray:
    """Algorithm 1 of Bellemare et al. (2017) as a plain loop: floor/ceil split of each atom's
    mass, all of it to one point where the atom lands exactly on the support."""
    dz = (v_max - v_min) / (k - 1)
    out = np.zeros((atoms.shape[0], k))
    for row in range(atoms.shape[0]):
        for tz, p in zip(atoms[row], probs[row], strict=True):
            b = (min(max(tz, v_min), v_max) - v_min) / dz
            lower, upper = int(np.floor(b)), int(np.ceil(b))
            if lower == upper:
                out[row, lower] += p
            else:
                out[row, lower] += p * (upper - b)
                out[row, upper] += p * (b - lower)
    return out


# Every example projects 3 rows of 11 atoms: one compiled shape.
jitted_projection = jax.jit(categorical_projection)


@settings(max_examples=50, deadline=None)
@given(
    st.integers(0, 2**31 - 1),
    st.floats(-3.0, 3.0),  # reward
    st.sampled_from([0.0, 0.5, 0.9, 1.0]),  # gamma * discount: terminal, shrink, identity
)
def test_categorical_projection_matches_algorithm_one(seed, reward, scale):
    k, v_min, v_max = 11, -2.0, 3.0
    support = np.linspace(v_min, v_max, k)
    rng = np.random.default_rng(seed)
    probs = rng.dirichlet(np.ones(k), size=3)
    atoms = reward + scale * support[None, :].repeat(3, axis=0)
    got = np.asarray(jitted_projection(jnp.asarray(atoms, jnp.float32), jnp.asarray(probs, jnp.float32),
                                       jnp.asarray(support, jnp.float32)))
    expected = project_reference(atoms, probs, v_min, v_max, k)
    np.testing.assert_allclose(got, expected, atol=2e-5)
    np.testing.assert_allclose(got.sum(axis=1), 1.0, atol=1e-5)  # mass is conserved


def test_categorical_projection_on_support_points_and_outside_the_range():
    support = jnp.asarray([0.0, 1.0, 2.0])
    # Atoms on points 1 and 2 exactly, one beyond v_max (clipped to 2), one halfway 0..1.
    atoms = jnp.asarray([[1.0, 2.0, 5.0], [0.5, -4.0, 2.0]])
    probs = jnp.asarray([[0.2, 0.3, 0.5], [0.4, 0.5, 0.1]])
    got = np.asarray(jitted_projection(atoms, probs, support))
    np.testing.assert_allclose(got, [[0.0, 0.2, 0.8], [0.5 + 0.2, 0.2, 0.1]], atol=1e-6)


def _c51_agent(**changes) -> DQN:
    return _agent(distributional=True, num_atoms=3, v_min=0.0, v_max=2.0, **changes)


def test_c51_q_values_are_the_means_of_the_distributions():
    agent = _c51_agent()
    # hidden = (): logits = obs @ w + b with 2 actions x 3 atoms. Zero weights, bias sets logits.
    bias = jnp.log(jnp.asarray([[1.0, 1.0, 2.0], [3.0, 1.0, 0.0 + 1e-9]])).ravel()
    params = [{"w": jnp.zeros((2, 6)), "b": bias}]
    q = np.asarray(jax.jit(agent.q_values)(params, jnp.zeros((1, 2))))
    # action 0: p = (.25, .25, .5) -> 0.25 + 1.0 = 1.25; action 1: p = (.75, .25, 0) -> 0.25.
    np.testing.assert_allclose(q, [[1.25, 0.25]], rtol=1e-5)


def test_c51_loss_is_the_cross_entropy_to_the_projected_target():
    """Support (0, 1, 2); uniform online logits (zero weights), so log p = -log 3 for every atom.
    Row 0: reward 0.5, gamma d = 0.5, target net uniform on (0, 1, 2) -> atoms (0.5, 1, 1.5):
    projection (1/6, 2/3, 1/6). Row 1 terminal, reward 1: all mass on atom 1. The cross-entropy
    to a uniform prediction is log 3 whatever the target, so the loss is log 3; the gradient on
    the bias of the chosen action's logits is (softmax - target) / B."""
    agent = _c51_agent()
    params = [{"w": jnp.zeros((2, 6)), "b": jnp.zeros((6,))}]
    batch = Transition(
        obs_tm1=jnp.zeros((2, 2)), action=jnp.asarray([1, 0], jnp.int32), reward_t=jnp.asarray([0.5, 1.0]),
        obs_t=jnp.zeros((2, 2)), discount_t=jnp.asarray([1.0, 0.0]),
    )
    ones = jnp.ones((2,))
    loss = lambda p: agent.loss_fn(p, p, batch, _hparams(gamma=0.5), ones)  # noqa: E731
    (value, errors), grads = jax.jit(lambda p: (loss(p), jax.grad(lambda q: loss(q)[0])(p)))(params)
    np.testing.assert_allclose(float(value), np.log(3.0), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(errors), [np.log(3.0)] * 2, rtol=1e-6)
    expected = np.zeros((2, 3))
    expected[1] = (np.full(3, 1 / 3) - [1 / 6, 2 / 3, 1 / 6]) / 2  # row 0 took action 1
    expected[0] = (np.full(3, 1 / 3) - [0.0, 1.0, 0.0]) / 2  # row 1 took action 0
    np.testing.assert_allclose(np.asarray(grads[0]["b"]).reshape(2, 3), expected, atol=1e-6)


def test_make_dqn_passes_the_c51_settings():
    cfg = config.load(None, ["dqn.distributional=true", "agent.num_atoms=21", "agent.v_min=0", "agent.v_max=100"])
    agent = make_dqn(cfg, EnvSpec(obs_shape=(4,), action=Discrete(2), max_steps=10))
    assert (agent.options.distributional, agent.agent.num_atoms, agent.agent.v_min, agent.agent.v_max) == (
        True, 21, 0.0, 100.0)
    state = jax.jit(agent.init)(jax.random.key(0))
    assert state.params[-1]["w"].shape == (64, 42)
    np.testing.assert_allclose(np.asarray(agent.support)[[0, 1, -1]], [0.0, 5.0, 100.0], rtol=1e-6)
