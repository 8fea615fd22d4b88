"""DDPG, TD3 and D4PG: the squashed policy and its bounds, the exploration noise (Gaussian, OU and
the spherical paper's sinusoid in the loop), the critic target (twin minimum, terminal rows,
TD3's smoothing, D4PG's projected distribution), the delayed actor, the semi-gradient, the
network shapes (separate actor and critic widths, the branched actor, the default unchanged),
and two continuous probes learnt through the real `make_train`:

  bandit      obs x ~ U[-1, 1], one step, reward 1 - (a - x)^2, terminal:
              mu*(x) = x, Q*(x, a) = 1 - (a - x)^2
  two steps   s0 = (x, 0) -> s1 = (x, 1) with reward 0, then reward 1 - (a - x)^2, terminal:
              Q*(s0, .) = gamma (needs the target actor to find a' = x), Q*(s1, a) = 1 - (a - x)^2
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs_mjx.core import Box, Discrete, EnvSpec, State, pytree_dataclass
from jaxrl_robots import config, explore, nets
from jaxrl_robots.agents import HParams, hparams, make_agent
from jaxrl_robots.agents.ddpg import DDPG, make_ddpg
from jaxrl_robots.config import AgentConfig, ConfigError, DDPGConfig
from jaxrl_robots.loop import make_train
from jaxrl_robots.replay import Transition

import helpers


def _hparams(**changes) -> HParams:
    """The default DDPG config's hyper-parameters with gamma 0.5, tau 0.25 and these values."""
    values = {"gamma": 0.5, "tau": 0.25, **changes}
    default = hparams(config.load(None, ["agent.algo=ddpg"]))
    return default.replace(**{k: jnp.asarray(v, jnp.float32) for k, v in values.items()})


def _agent(**changes) -> DDPG:
    """A DDPG-family agent (`algo` "ddpg" unless changed) with these options, each in the config
    section that declares it (`helpers.make_agent_of`)."""
    options = dict(obs_dim=2, low=(-2.0, 0.0), high=(2.0, 1.0), algo="ddpg", hidden=(8,), layer_norm=False,
                   max_grad_norm=0.0)
    options.update(changes)
    return helpers.make_agent_of(DDPG, options, agent=AgentConfig, options=DDPGConfig)


# `call(agent, "name", *args)` is `agent.name(*args)` compiled as one program per agent and method
# (the agent, a frozen dataclass, is static: equal agents share the program) instead of op by op.
call = jax.jit(lambda agent, method, *args: getattr(agent, method)(*args), static_argnums=(0, 1))


# ---- the policy and exploration --------------------------------------------------------------


def test_policy_and_noisy_actions_stay_inside_the_bounds():
    agent = _agent()
    state = call(agent, "init", jax.random.key(0))
    # Big weights push tanh to +-1: the actions reach the bounds but never cross them.
    state = dataclasses.replace(state, actor=jax.tree.map(lambda x: 100.0 * x, state.actor))
    obs = jax.random.normal(jax.random.key(1), (512, 2)) * 10
    for action in (call(agent, "greedy", state, obs),
                   call(agent, "act", state, jax.random.key(2), obs, jnp.int32(0), _hparams(noise_std=3.0))):
        a = np.asarray(action)
        assert a.shape == (512, 2)
        assert np.all(a[:, 0] >= -2) and np.all(a[:, 0] <= 2) and np.all(a[:, 1] >= 0) and np.all(a[:, 1] <= 1)


def test_exploration_noise_is_scaled_to_each_half_range():
    agent = _agent()
    state = call(agent, "init", jax.random.key(0))
    # Zero the actor: mu(s) = the centre (0, 0.5); the noise std is 0.1 half-ranges = (0.2, 0.05).
    state = dataclasses.replace(state, actor=jax.tree.map(jnp.zeros_like, state.actor))
    a = np.asarray(call(agent, "act", state, jax.random.key(3), jnp.zeros((20000, 2)), jnp.int32(0), _hparams()))
    np.testing.assert_allclose(a.mean(0), [0.0, 0.5], atol=0.005)
    np.testing.assert_allclose(a.std(0), [0.2, 0.05], rtol=0.03)


# ---- the critic target ---------------------------------------------------------------------------


def _constant_critic(value: float, obs_dim: int = 2, action_dim: int = 2) -> list:
    """A critic with no hidden layer whose output is `value` everywhere."""
    return [{"w": jnp.zeros((obs_dim + action_dim, 1)), "b": jnp.full((1,), value)}]


BATCH = Transition(
    obs_tm1=jnp.zeros((2, 2)), action=jnp.zeros((2, 2)), reward_t=jnp.asarray([1.0, 2.0]),
    obs_t=jnp.ones((2, 2)), discount_t=jnp.asarray([1.0, 0.0]),  # row 1 terminal
)


@pytest.mark.parametrize("twin", [False, True], ids=["ddpg", "td3"])
def test_critic_target_takes_the_twin_minimum_and_ignores_terminal_rows(twin):
    agent = _agent(algo="td3" if twin else "ddpg")  # constant critics: the smoothing noise changes nothing
    state = call(agent, "init", jax.random.key(0))
    targets = (_constant_critic(3.0), _constant_critic(-1.0))[: 2 if twin else 1]
    state = dataclasses.replace(state, target_critics=targets)
    y = np.asarray(call(agent, "critic_target", state, jax.random.key(1), BATCH, _hparams(gamma=0.5)))
    # DDPG: 1 + 0.5 * 3 = 2.5; TD3: 1 + 0.5 * min(3, -1) = 0.5; the terminal row is its reward, 2.
    np.testing.assert_allclose(y, [0.5 if twin else 2.5, 2.0], rtol=1e-6)


def test_target_smoothing_noise_is_clipped_and_absent_without_td3():
    plain, smooth = _agent(), _agent(algo="td3")
    state = call(plain, "init", jax.random.key(0))
    obs = jnp.zeros((4096, 2))
    base = np.asarray(call(plain, "target_action", state.target_actor, jax.random.key(1), obs, _hparams()))
    assert np.all(base == base[0])  # no noise: the same action for the same obs
    noisy = np.asarray(call(smooth, "target_action", state.target_actor, jax.random.key(1), obs,
                            _hparams(target_noise=10.0, target_noise_clip=0.25)))
    # Noise clipped at 0.25 half-ranges (0.5 and 0.125 here), then the bounds.
    shift = noisy - base
    assert np.abs(shift[:, 0]).max() <= 0.5 + 1e-6 and np.abs(shift[:, 1]).max() <= 0.125 + 1e-6
    assert np.abs(shift[:, 0]).max() > 0.49  # the clip is reached with std 10


def test_actor_moves_only_every_policy_delay_updates_and_critic_every_update():
    agent = _agent(algo="td3", policy_delay=3)
    state = call(agent, "init", jax.random.key(0))
    batch = dataclasses.replace(BATCH, obs_tm1=jnp.asarray([[1.0, -1.0], [0.5, 2.0]]),
                                action=jnp.asarray([[0.5, 0.2], [-1.0, 0.9]]))
    update = jax.jit(agent.update)
    actors, critics = [state.actor], [state.critics]
    for i in range(6):
        state, info = update(state, jax.random.key(i), batch, _hparams(actor_lr=0.1, lr=0.1))
        actors.append(state.actor)
        critics.append(state.critics)
    changed = lambda a, b: any(not np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b),  # noqa: E731
                                                                     strict=True))
    assert [changed(actors[i], actors[i + 1]) for i in range(6)] == [False, False, True, False, False, True]
    assert all(changed(critics[i], critics[i + 1]) for i in range(6))
    assert info["errors"].shape == (2,)


def test_critic_gradient_treats_the_target_as_fixed():
    """With target params equal to the online ones, d loss / d critic is -mean td * dQ/dtheta only.
    For a linear critic Q = x @ w + b the gradient on b is -mean(td)."""
    agent = _agent()
    critic = [{"w": jnp.asarray([[0.5], [-0.5], [1.0], [0.25]]), "b": jnp.asarray([0.1])}]
    state = dataclasses.replace(call(agent, "init", jax.random.key(0)), critics=(critic,), target_critics=(critic,))
    batch = dataclasses.replace(BATCH, obs_tm1=jnp.asarray([[1.0, 0.0], [0.0, 1.0]]))
    target = call(agent, "critic_target", state, jax.random.key(1), batch, _hparams(gamma=0.5))
    grads = jax.jit(jax.grad(lambda c: agent.critic_loss(c, target, batch, jnp.ones((2,)))[0]))((critic,))
    td = np.asarray(target) - np.asarray(call(agent, "q", critic, batch.obs_tm1, batch.action))
    np.testing.assert_allclose(float(grads[0][0]["b"][0]), -td.mean(), rtol=1e-5)


def test_preact_penalty_pulls_a_saturated_actor_back_and_is_nothing_at_zero():
    """An actor whose output bias puts tanh at +-9 (the balancer's collapsed DDPG runs): through the
    critic its gradient has all but vanished; the pre-tanh penalty gives it one towards the middle."""
    agent = _agent()
    state = call(agent, "init", jax.random.key(0))
    actor = [*state.actor[:-1], {**state.actor[-1], "b": jnp.asarray([9.0, -9.0])}]
    obs = jax.random.normal(jax.random.key(1), (16, 2))
    critic = state.critics[0]

    @jax.jit
    def q_only_and_loss(actor, critic, obs):  # one program: the two means are the same computation
        q_only = -jnp.mean(agent.q(critic, obs, agent.policy(actor, obs)))
        return q_only, agent.actor_loss(actor, critic, obs, jnp.float32(0.0))

    q_only, loss = q_only_and_loss(actor, critic, obs)
    assert float(loss) == float(q_only)
    grad = jax.jit(jax.grad(agent.actor_loss))
    bias_grad_q, bias_grad_l2 = (grad(actor, critic, obs, jnp.float32(l2))[-1]["b"] for l2 in (0.0, 0.01))
    assert float(jnp.max(jnp.abs(bias_grad_q))) < 1e-5  # tanh'(9) = 6e-8
    pre = call(agent, "actor_out", actor, obs)
    # d/db_j of 0.01 mean over (16, 2) of pre^2: 0.01 * 2 * mean_b pre_bj / 2.
    np.testing.assert_allclose(bias_grad_l2 - bias_grad_q, 0.01 * np.mean(pre, axis=0), rtol=1e-4)
    stepped = [*actor[:-1], {**actor[-1], "b": actor[-1]["b"] - 10.0 * bias_grad_l2}]
    assert np.mean(np.abs(call(agent, "actor_out", stepped, obs))) < np.mean(np.abs(pre))


def test_d4pg_target_is_the_projected_shifted_distribution():
    """Support (0, 1, 2); the target critic puts all mass on atom 2 (value 2). Row 0: 0.5 + 0.25 * 2
    = 1, exactly atom 1. Row 1 is terminal: its reward 2 (atom 2), whatever the critic says."""
    agent = _agent(algo="d4pg", num_atoms=3, v_min=0.0, v_max=2.0)
    state = call(agent, "init", jax.random.key(0))
    peaked = [{"w": jnp.zeros((4, 3)), "b": jnp.asarray([-30.0, -30.0, 30.0])}]
    state = dataclasses.replace(state, target_critics=(peaked,))
    batch = dataclasses.replace(BATCH, reward_t=jnp.asarray([0.5, 2.0]))
    target = np.asarray(call(agent, "categorical_target", state, jax.random.key(1), batch, _hparams(gamma=0.25)))
    np.testing.assert_allclose(target, [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], atol=1e-6)
    assert float(call(agent, "q", peaked, jnp.zeros((1, 2)), jnp.zeros((1, 2)))[0]) == pytest.approx(2.0, abs=1e-6)
    loss, errors = call(agent, "critic_loss", state.critics, jnp.asarray(target), batch, jnp.ones((2,)))
    assert errors.shape == (2,) and float(loss) == pytest.approx(float(errors.mean()), rel=1e-6)


def test_critic_action_layer_one_feeds_the_action_after_the_first_hidden_layer():
    agent = _agent(hidden=(8, 6), critic_action_layer=1)
    critic = call(agent, "init", jax.random.key(0)).critics[0]
    assert critic["obs"]["w"].shape == (2, 8)  # observation only
    assert [layer["w"].shape for layer in critic["joint"]] == [(8 + 2, 6), (6, 1)]
    obs, action = jnp.ones((3, 2)), jnp.zeros((3, 2))
    dq_da = jax.jit(jax.grad(lambda a: jnp.sum(agent.q(critic, obs, a))))(action)
    assert dq_da.shape == (3, 2) and np.any(np.asarray(dq_da) != 0)


# ---- network shapes ------------------------------------------------------------------------------

SPEC_2D = EnvSpec(obs_shape=(6,), action=Box(low=(-1.0, 0.0), high=(1.0, 2.0)), max_steps=10)


def test_the_default_config_builds_the_same_params_as_before():
    """Empty actor_hidden / critic_hidden and no branch: the actor and critic are `agent.hidden`
    MLPs drawn from the same keys as before those options existed (bit-identical)."""
    for layer_norm in (False, True):
        norm = "true" if layer_norm else "false"
        cfg = config.load(None, ["agent.algo=td3", "agent.hidden=[16, 8]", f"agent.layer_norm={norm}"])
        state = make_ddpg(cfg, SPEC_2D).init(jax.random.key(0))
        key_actor, *key_critics = jax.random.split(jax.random.key(0), 3)
        expected_actor = nets.init_mlp(key_actor, (6, 16, 8, 2), layer_norm)
        expected_critics = tuple(nets.init_mlp(k, (6 + 2, 16, 8, 1), layer_norm) for k in key_critics)
        for got, want in ((state.actor, expected_actor), (state.critics, expected_critics)):
            assert jax.tree.structure(got) == jax.tree.structure(want)
            for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
                np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_the_spherical_papers_networks_a_branched_normed_actor_and_a_five_layer_critic():
    cfg = config.load(None, ["agent.algo=ddpg", "ddpg.actor_hidden=[32, 32, 32, 16]", "ddpg.actor_branch_layer=3",
                             "ddpg.actor_layer_norm=true", "ddpg.critic_hidden=[24, 24, 24, 24, 24]",
                             "ddpg.critic_action_layer=1"])
    agent = make_ddpg(cfg, SPEC_2D)
    state = call(agent, "init", jax.random.key(0))
    trunk, heads = state.actor["trunk"], state.actor["heads"]
    assert [layer["w"].shape for layer in trunk] == [(6, 32), (32, 32), (32, 32)]
    assert [[layer["w"].shape for layer in head] for head in heads] == [[(32, 16), (16, 1)]] * 2
    assert all("scale" in layer for layer in [*trunk, heads[0][0], heads[1][0]]) and "scale" not in heads[0][1]
    critic = state.critics[0]  # 5 hidden layers, the action after the first, no layer norm
    assert critic["obs"]["w"].shape == (6, 24) and "scale" not in critic["obs"]
    assert [layer["w"].shape for layer in critic["joint"]] == [(24 + 2, 24)] + [(24, 24)] * 3 + [(24, 1)]
    assert all(set(layer) == {"w", "b"} for layer in critic["joint"])
    action = np.asarray(call(agent, "greedy", state, jax.random.normal(jax.random.key(1), (64, 6))))
    assert action.shape == (64, 2) and np.all(action[:, 1] >= 0) and np.all(action[:, 1] <= 2)


def test_a_zero_low_bound_makes_tanh_the_papers_sigmoid_wheel_output():
    """tanh onto [0, high] is high (1 + tanh(x)) / 2 = high sigmoid(2x): the paper's sigmoid output
    for the non-negative wheel torque, with no activation option."""
    agent = make_ddpg(config.load(None, ["agent.algo=ddpg", "agent.hidden=[8]", "ddpg.actor_branch_layer=1"]),
                      SPEC_2D)
    actor = call(agent, "init", jax.random.key(0)).actor
    obs = 3 * jax.random.normal(jax.random.key(1), (256, 6))
    pre = np.asarray(call(agent, "actor_out", actor, obs))
    action = np.asarray(call(agent, "policy", actor, obs))
    np.testing.assert_allclose(action[:, 1], 2.0 * np.asarray(jax.nn.sigmoid(2 * pre[:, 1])), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(action[:, 0], np.tanh(pre[:, 0]), rtol=1e-5, atol=1e-6)


def test_make_ddpg_refuses_discrete_actions_and_builds_td3_from_config():
    discrete = EnvSpec(obs_shape=(3,), action=Discrete(2), max_steps=10)
    with pytest.raises(ConfigError, match="continuous"):
        make_ddpg(config.load(None, ["agent.algo=ddpg"]), discrete)
    box = EnvSpec(obs_shape=(3,), action=Box(low=(-1.0,), high=(1.0,)), max_steps=10)
    td3 = make_ddpg(config.load(None, ["agent.algo=td3", "ddpg.policy_delay=3"]), box)
    assert (td3.twin, td3.policy_delay, td3.smooth_target, td3.low, td3.high) == (True, 3, True, (-1.0,), (1.0,))
    ddpg = make_ddpg(config.load(None, ["agent.algo=ddpg", "ddpg.policy_delay=3"]), box)
    assert (ddpg.twin, ddpg.policy_delay, ddpg.smooth_target, ddpg.distributional) == (False, 1, False, False)
    d4pg = make_ddpg(config.load(None, ["agent.algo=d4pg", "agent.num_atoms=11"]), box)
    assert (d4pg.twin, d4pg.distributional, d4pg.agent.num_atoms) == (False, True, 11)
    assert jax.eval_shape(d4pg.init, jax.random.key(0)).critics[0][-1]["w"].shape[-1] == 11
    with pytest.raises(ConfigError, match="discrete"):
        make_agent(config.load(None, ["agent.algo=dqn"]), box)


# ---- learning probes -----------------------------------------------------------------------------


@pytree_dataclass
class ProbeInfo:
    steps: jax.Array


@pytree_dataclass
class ContinuousProbe:
    """obs (2,) = (x, phase); x ~ U[-1, 1] per episode. With `two_steps`, phase 0 -> 1 with reward
    0, then one step with reward 1 - (a - x)^2 that terminates; else only that step. A pytree whose
    leaf is `two_steps`, so that a program taking the probe as an argument serves both kinds."""

    two_steps: bool | jax.Array

    @property
    def spec(self) -> EnvSpec:
        # A bound on an episode's steps, the same for both kinds (the greedy check stops once all
        # its episodes have ended).
        return EnvSpec(obs_shape=(2,), action=Box(low=(-1.0,), high=(1.0,)), max_steps=2)

    def reset(self, key: jax.Array) -> State:
        key_x, key_env = jax.random.split(key)
        x = jax.random.uniform(key_x, (), jnp.float32, -1.0, 1.0)
        obs = jnp.stack([x, jnp.where(self.two_steps, 0.0, 1.0).astype(jnp.float32)])
        zero = jnp.zeros((), jnp.float32)
        return State(obs=obs, reward=zero, terminated=jnp.zeros((), bool), truncated=jnp.zeros((), bool),
                     final_obs=obs, physics=obs, info=ProbeInfo(steps=jnp.zeros((), jnp.int32)),
                     metrics={"success": zero}, key=key_env)

    def step(self, state: State, action: jax.Array) -> State:
        x, phase = state.obs[0], state.obs[1]
        last = phase >= 1.0
        reward = jnp.where(last, 1.0 - jnp.square(action[0] - x), 0.0)
        obs = jnp.stack([x, jnp.float32(1.0)])
        return dataclasses.replace(state, obs=obs, reward=reward, terminated=last, truncated=jnp.zeros((), bool),
                                   final_obs=obs, physics=obs, info=ProbeInfo(steps=state.info.steps + 1),
                                   metrics={"success": (reward > 0.99).astype(jnp.float32)})


PROBE = (
    "agent.hidden=[32, 32]", "agent.lr=3e-3", "ddpg.actor_lr=1e-3", "agent.tau=0.05", "agent.gamma=0.5",
    "explore.noise_std=0.3", "replay.kind=uniform", "replay.capacity=8192", "replay.batch_size=64",
    "train.num_envs=8", "train.total_env_steps=8192", "train.chunk_env_steps=2048", "train.learning_starts=256",
    "train.updates_per_train=4",
    "train.eval_envs=8", "train.eval_episodes=1",
)
X = np.linspace(-0.9, 0.9, 7, dtype=np.float32)


D4PG_SUPPORT = ("agent.num_atoms=31", "agent.v_min=-1.0", "agent.v_max=2.0")
TD3_RUN = ("agent.algo=td3", "train.total_env_steps=12288")  # the two-step probe's run, longer than the bandit's


BANDIT_VARIANTS = {
    "ddpg": ("agent.algo=ddpg",),
    # The two-step probe's run: the two differ only in the probe's traced `two_steps`.
    "td3": TD3_RUN,
    "d4pg": ("agent.algo=d4pg", *D4PG_SUPPORT),
    # The action entering after a ReLU layer learns the parabola more slowly: twice the steps.
    "ddpg_action_at_layer_1": ("agent.algo=ddpg", "ddpg.critic_action_layer=1", "train.total_env_steps=16384"),
    # One-step episodes restart the OU process every step: it explores as Gaussian noise does.
    "ddpg_ou": ("agent.algo=ddpg", "explore.noise=ou"),
    # One-step episodes: t = 0, noise N(A sin(phi), sigma^2) per episode, on in p(n) of them
    # (1 down to 0.25 over the first 4000 of the run's 8192 episodes).
    "ddpg_sinusoid": ("agent.algo=ddpg", "explore.noise=sinusoid"),
    # The branched, layer-normed actor (one branch for the one action) on its own widths.
    "ddpg_branched_actor": ("agent.algo=ddpg", "ddpg.actor_hidden=[32, 32]", "ddpg.actor_branch_layer=1",
                            "ddpg.actor_layer_norm=true", "ddpg.critic_hidden=[32, 32, 32]"),
}
# name: (two_steps, overrides) of every learning probe's run.
PROBE_RUNS = {**{name: (False, overrides) for name, overrides in BANDIT_VARIANTS.items()}, "two_steps": (True, TD3_RUN)}
LAST_OBS = np.stack([X, np.ones(7, np.float32)], axis=1)  # the rewarded step at the 7 targets
FIRST_OBS = np.stack([X, np.zeros(7, np.float32)], axis=1)  # the two-step probe's first step


@pytree_dataclass
class ProbeRun:
    """What the learning tests read of a run, after it."""

    final_return: jax.Array  # () the last chunk's greedy mean return
    greedy: jax.Array  # (7, 1) greedy actions at LAST_OBS
    q: jax.Array  # (7,) the first critic's Q at (LAST_OBS, 0)
    q_first: jax.Array  # (7,) the first critic's Q at (FIRST_OBS, the greedy action there)


@pytest.fixture(scope="module")
def probe_runs() -> dict[str, ProbeRun]:
    """Every run of `PROBE_RUNS` from key 0, as one program: XLA compiles what the runs share (the
    probe, the loop, the greedy check, most of each agent) once. The probe's `two_steps` is an
    argument of the program, so that the two-step run and the TD3 bandit's are the same code."""
    cfgs = {name: config.load(None, [*PROBE, *overrides]) for name, (_, overrides) in PROBE_RUNS.items()}
    spec = ContinuousProbe(two_steps=False).spec  # both kinds' (see `spec`)
    made = {name: make_agent(cfg, spec) for name, cfg in cfgs.items()}

    def train_all(two_steps: dict, hparams: dict) -> dict:
        out = {}
        for name, cfg in cfgs.items():
            agent = made[name][0]
            env = ContinuousProbe(two_steps=two_steps[name])
            state, metrics = make_train(env, agent, cfg).train(jax.random.key(0), hparams[name])
            state = state.agent
            out[name] = ProbeRun(
                final_return=metrics["eval_mean_return"][-1], greedy=agent.greedy(state, LAST_OBS),
                q=agent.q(state.critics[0], LAST_OBS, jnp.zeros((7, 1))),
                q_first=agent.q(state.critics[0], FIRST_OBS, agent.greedy(state, FIRST_OBS)))
        return out

    two_steps = {name: np.asarray(flag) for name, (flag, _) in PROBE_RUNS.items()}
    return jax.device_get(jax.jit(train_all)(two_steps, {name: hp for name, (_, hp) in made.items()}))


@pytest.fixture(scope="module", params=list(BANDIT_VARIANTS))
def bandit_run(request, probe_runs) -> ProbeRun:
    return probe_runs[request.param]


def test_bandit_actor_picks_the_observed_target_and_critic_learns_the_parabola(bandit_run):
    # Measured over seeds 0-5 of every variant (2-core CPU): the actor's largest error at the 7
    # targets 0.008-0.113 (seed 0 of DDPG 0.089, seed 3 of OU 0.113: 0.1 would pass or fail with
    # the seed and the CPU), the critic's 0.007-0.086, the greedy return at least 0.993; an
    # untrained actor's largest error is 0.78-1.59 (seeds 0-5).
    np.testing.assert_allclose(bandit_run.greedy[:, 0], X, atol=0.15)
    np.testing.assert_allclose(bandit_run.q, 1.0 - X**2, atol=0.1)
    assert float(bandit_run.final_return) > 0.98


def test_two_steps_bootstrap_through_the_target_actor(probe_runs):
    q0 = probe_runs["two_steps"].q_first
    # gamma * max_a (1 - (a - x)^2) = gamma; measured, seeds 0-5: within 0.017-0.038 of it.
    np.testing.assert_allclose(q0, 0.5, atol=0.1)


def test_a_td3_run_writes_its_branched_actor_as_the_policy_evaluates_and_exports_it(tmp_path):
    """The runner saves the actor (the greedy policy, here branched) to policy.npz, `eval` rebuilds
    the agent from it, and the numpy export runs it as the JAX actor does."""
    from jaxrl_robots import checkpoint, export, run
    from jaxrl_robots.policy_runtime import Policy

    cfg = config.load(None, ["env.name=pendulum", "agent.algo=td3", "agent.hidden=[16]", "ddpg.actor_hidden=[16, 8]",
                             "ddpg.actor_branch_layer=1", "ddpg.actor_layer_norm=true", "train.num_envs=4",
                             "train.total_env_steps=512", "train.chunk_env_steps=256", "train.learning_starts=128",
                             "replay.kind=uniform", "replay.capacity=1024", "replay.batch_size=32",
                             "train.eval_envs=2", "train.eval_episodes=1", "eval.episodes=2"])
    summary = run.train(cfg, tmp_path / "run", progress=False)
    assert summary["env_steps"] == 512.0
    trainer, hparams = run.build(cfg)
    state = checkpoint.load(tmp_path / "run" / run.CHECKPOINT_FILE, run.state_template(trainer, hparams))
    policy = checkpoint.load(tmp_path / "run" / run.POLICY_FILE, run.policy_template(trainer))
    for a, b in zip(jax.tree.leaves(policy), jax.tree.leaves(state.agent.actor), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    result = run.evaluate(tmp_path / "run")
    assert result["episodes"] == 2.0 and result["mean_length"] == 200.0 and result["mean_return"] < 0
    assert set(policy) == {"trunk", "heads"} and len(policy["heads"]) == 1
    meta = export.export_run(tmp_path / "run", tmp_path / "policy.npz")
    assert meta["network"]["branch_layer"] == 1 and meta["action"] == {"type": "box", "low": [-2.0], "high": [2.0]}
    obs = np.random.default_rng(0).standard_normal((512, 3)).astype(np.float32)
    greedy = np.asarray(jax.jit(trainer.agent.greedy)(state.agent, obs))
    np.testing.assert_allclose(Policy.load(tmp_path / "policy.npz").act(obs), greedy, rtol=0, atol=1e-5)


def test_ou_noise_has_its_stationary_std_and_lag_one_correlation():
    theta, sigma, steps = 0.15, 0.2, 400
    def body(x, key):
        x = explore.ou_step(x, key, theta, jnp.float32(sigma))
        return x, x
    _, path = jax.lax.scan(body, jnp.zeros((20_000, 1)), jax.random.split(jax.random.key(3), steps))
    late = np.asarray(path[100:, :, 0])  # 100 steps: (1 - theta)^100 ~ 1e-7 of the start left
    assert late.std() == pytest.approx(sigma / np.sqrt(theta * (2 - theta)), rel=0.02)
    lag_one = np.mean(late[1:] * late[:-1]) / np.mean(late * late)
    assert lag_one == pytest.approx(1 - theta, abs=0.01)


def test_ou_state_carries_within_an_episode_and_restarts_at_zero_after_it():
    env = ContinuousProbe(two_steps=True)  # every episode: 2 steps
    cfg = config.load(None, [*PROBE, "agent.algo=ddpg", "explore.noise=ou"])
    agent, hparams = make_agent(cfg, env.spec)
    trainer = make_train(env, agent, cfg)
    act_and_step = jax.jit(trainer.act_and_step)  # one program for the three steps below
    state = jax.jit(trainer.init)(jax.random.key(0), hparams)
    assert state.noise.shape == (8, 1) and not np.any(np.asarray(state.noise))
    first, _, done = act_and_step(state, hparams)
    assert not np.any(np.asarray(done)) and np.all(np.asarray(first.noise) != 0)
    # The first step's action is mu(s) + noise * half-range (half-range 1 here).
    mu = call(agent, "greedy", state.agent, state.env_state.obs)
    taken = np.clip(np.asarray(mu + first.noise), -1, 1)
    _, batch, _ = act_and_step(state, hparams)
    np.testing.assert_allclose(np.asarray(batch.action), taken, atol=1e-6)
    second, _, done = act_and_step(first, hparams)
    assert np.all(np.asarray(done)) and not np.any(np.asarray(second.noise))


def test_sinusoid_state_is_fixed_within_an_episode_and_redrawn_after_it():
    env = ContinuousProbe(two_steps=True)  # every episode: 2 steps
    cfg = config.load(None, [*PROBE, "agent.algo=ddpg", "explore.noise=sinusoid", "explore.sinusoid_dt=0.1"])
    agent, hparams = make_agent(cfg, env.spec)
    trainer = make_train(env, agent, cfg)
    act_and_step = jax.jit(trainer.act_and_step)  # one program for the two steps below
    state = jax.jit(trainer.init)(jax.random.key(0), hparams)
    noise = state.noise
    assert isinstance(noise, explore.SinusoidNoise) and noise.phase.shape == (8, 1)
    assert np.all(np.asarray(noise.noisy)) and not np.any(np.asarray(noise.steps))
    first, batch, done = act_and_step(state, hparams)
    assert not np.any(np.asarray(done))
    for name in ("amplitude", "omega", "sigma", "phase", "noisy"):
        np.testing.assert_array_equal(np.asarray(getattr(first.noise, name)), np.asarray(getattr(noise, name)))
    assert np.all(np.asarray(first.noise.steps) == 1) and int(first.noise.episodes) == 0
    # The action is mu(s) + noise_std * eps, eps of eqs. 3.1-3.4 at t = 0 (half-range 1 here).
    _, key_act, _ = jax.random.split(state.key, 3)
    eps = jax.jit(explore.sinusoid_noise, static_argnums=2)(noise, key_act, 0.1)
    mu = call(agent, "greedy", state.agent, state.env_state.obs)
    np.testing.assert_allclose(np.asarray(batch.action), np.clip(np.asarray(mu + 0.3 * eps), -1, 1), atol=1e-6)
    second, _, done = act_and_step(first, hparams)
    assert np.all(np.asarray(done)) and int(second.noise.episodes) == 8 and not np.any(np.asarray(second.noise.steps))
    for name in ("amplitude", "omega", "sigma", "phase"):
        assert np.all(np.asarray(getattr(second.noise, name)) != np.asarray(getattr(noise, name))), name
