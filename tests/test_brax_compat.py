"""`envs_mjx.brax_compat` both ways, against the other side stepped directly, and trained by the
other side's learner:

  ours -> brax   Pendulum through `to_brax` steps as Pendulum itself (obs, reward, done,
                 truncation); under brax's training wrappers brax's `episode_length` is the time
                 limit; brax's SAC learns the swing-up (greedy return far above the zero torque's)
  brax -> ours   brax's inverted_pendulum through `from_brax` steps as brax's env itself (obs,
                 reward, done as terminated, our truncation at max_steps); our TD3 learns to
                 balance it, greedy episodes many times longer than random ones
"""

from __future__ import annotations

import dataclasses
import functools
import math
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.wrappers import training as brax_training

import envs_mjx
from envs_mjx import brax_compat
from envs_mjx.classic import CartPole, Pendulum, PendulumConfig
from envs_mjx.core import AutoReset, Box, EnvSpec, State, pytree_dataclass, start_state
from jaxrl_robots import config
from jaxrl_robots.agents import make_agent
from jaxrl_robots.loop import make_train

# ---- the registry and errors --------------------------------------------------------------------


def test_importing_envs_mjx_and_making_our_envs_does_not_import_brax():
    code = "import sys, envs_mjx; envs_mjx.make('pendulum'); assert 'brax' not in sys.modules, 'brax imported'"
    subprocess.run([sys.executable, "-c", code], check=True, cwd=Path(__file__).resolve().parent.parent)


def test_registry_makes_brax_envs_with_our_time_limit_and_brax_settings():
    env = envs_mjx.make("brax:inverted_pendulum", max_steps=20, n_frames=3)
    assert isinstance(env, brax_compat.FromBrax)
    assert env.spec == EnvSpec(obs_shape=(4,), action=Box(low=(-1.0,), high=(1.0,)), max_steps=20)
    assert env.brax_env._n_frames == 3


def test_unknown_brax_env_name_and_setting_are_unknown_env_errors():
    with pytest.raises(envs_mjx.UnknownEnvError, match="brax has no env 'no_such_env'.*brax:inverted_pendulum"):
        envs_mjx.make("brax:no_such_env")
    with pytest.raises(envs_mjx.UnknownEnvError, match="brax:inverted_pendulum.*no_such_setting"):
        envs_mjx.make("brax:inverted_pendulum", no_such_setting=1)


def test_from_brax_refuses_an_env_in_brax_training_wrappers():
    bare = brax_compat.get_brax_env("inverted_pendulum")
    with pytest.raises(ValueError, match="EpisodeWrapper; pass the bare env"):
        brax_compat.from_brax(brax_training.EpisodeWrapper(bare, 1000, 1))


def test_to_brax_refuses_discrete_actions():
    with pytest.raises(ValueError, match=r"Discrete\(2\) actions; brax's trainers .* only Box"):
        brax_compat.to_brax(CartPole())


def test_to_brax_refuses_an_env_in_our_auto_reset():
    with pytest.raises(ValueError, match="pass the bare env, not AutoReset"):
        brax_compat.to_brax(AutoReset(Pendulum()))


# ---- ours -> brax: stepping ----------------------------------------------------------------------

TOL = dict(rtol=1e-6, atol=1e-6)


def _dyadic_actions(key, shape) -> jax.Array:
    """Random brax actions k / 8 in [-1, 1], so that to_brax's affine map onto our [-2, 2] is exact
    (a rounding difference in the torque would grow along a float32 pendulum trajectory)."""
    return jax.random.randint(key, shape, -8, 9).astype(jnp.float32) / 8.0


def test_to_brax_with_time_limit_steps_as_our_pendulum():
    """300 random brax actions a in [-1, 1], our torque 2a: obs, reward and physics as ours, `done` on
    our truncation every 100 steps with info["truncation"] = 1; both restart from the same key."""
    env = Pendulum(PendulumConfig(max_steps=100))
    benv = brax_compat.to_brax(env, time_limit=True)
    assert (benv.observation_size, benv.action_size) == (3, 1)
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    breset, bstep = jax.jit(benv.reset), jax.jit(benv.step)
    keys = jax.random.split(jax.random.key(0), 4)
    actions = np.asarray(_dyadic_actions(jax.random.key(1), (300, 1)))
    ours, theirs = reset(keys[0]), breset(keys[0])
    episode, ends = 0, []
    for t, a in enumerate(actions):
        ours, theirs = step(ours, 2.0 * a), bstep(theirs, a)
        np.testing.assert_allclose(theirs.obs, ours.obs, **TOL)
        np.testing.assert_allclose(theirs.reward, ours.reward, **TOL)
        np.testing.assert_allclose(theirs.pipeline_state.physics, ours.physics, **TOL)
        assert bool(ours.terminated) is False
        assert float(theirs.done) == float(ours.truncated) == float(theirs.info["truncation"])
        assert bool(ours.truncated) == ((t + 1) % 100 == 0)
        if ours.truncated:
            ends.append(t + 1)
            episode += 1
            ours, theirs = reset(keys[episode]), breset(keys[episode])
    assert ends == [100, 200, 300]


@pytree_dataclass
class DriftInfo:
    steps: jax.Array  # () int32


@dataclasses.dataclass(frozen=True)
class Drift:
    """Probe: x starts at 0, moves by the action in [-0.5, 0.5]; terminates when x > 1 (on step 3
    at full speed); reward x; time limit 3 steps."""

    spec = EnvSpec(obs_shape=(1,), action=Box(low=(-0.5,), high=(0.5,)), max_steps=3)

    def reset(self, key):
        return start_state(jnp.zeros((1,), jnp.float32), None, DriftInfo(steps=jnp.zeros((), jnp.int32)), {}, key)

    def step(self, state: State, action):
        x = state.obs + action
        steps = state.info.steps + 1
        return dataclasses.replace(state, obs=x, final_obs=x, reward=x[0], terminated=x[0] > 1.0,
                                   truncated=steps >= self.spec.max_steps, info=DriftInfo(steps=steps))


@pytest.mark.parametrize("brax_action, done_at_3, truncation_at_3", [(1.0, 1.0, 0.0), (-1.0, 1.0, 1.0)])
def test_to_brax_termination_wins_over_a_truncation_on_the_same_step(brax_action, done_at_3, truncation_at_3):
    """brax +1 is our +0.5: x = 0.5, 1.0, 1.5 terminates on step 3, the time limit's step: done,
    no truncation (no bootstrap). brax -1 never terminates: step 3 is a truncation."""
    benv = brax_compat.to_brax(Drift(), time_limit=True)
    state = benv.reset(jax.random.key(0))
    rows = []
    for _ in range(3):
        state = benv.step(state, jnp.full((1,), brax_action))
        rows.append((float(state.obs[0]), float(state.done), float(state.info["truncation"])))
    x = 0.5 * brax_action
    assert rows == [(x, 0.0, 0.0), (2 * x, 0.0, 0.0), (3 * x, done_at_3, truncation_at_3)]


def test_under_brax_training_wrappers_episode_length_rules():
    """brax's `training.wrap` (what sac.train and ppo.train apply) over to_brax(Pendulum with its
    own limit of 8 steps), episode_length 20: done and truncation at steps 20 and 40 only; each
    episode restarts from the env's first state; rewards are our env's from that state."""
    env = Pendulum(PendulumConfig(max_steps=8))
    wrapped = brax_training.wrap(brax_compat.to_brax(env), episode_length=20)
    keys = jax.random.split(jax.random.PRNGKey(0), 2)  # brax's raw keys
    actions = _dyadic_actions(jax.random.key(1), (50, 2, 1))

    def brax_roll(state, a):
        state = wrapped.step(state, a)
        return state, (state.reward, state.done, state.info["truncation"], state.obs)

    first = jax.jit(wrapped.reset)(keys)
    _, (reward, done, truncation, obs) = jax.jit(lambda s: jax.lax.scan(brax_roll, s, actions))(first)
    ends = [t + 1 for t in range(50) if done[t].all()]
    assert ends == [20, 40] and float(done.sum()) == 2 * 2
    np.testing.assert_array_equal(truncation, done)  # every end is a time limit: bootstrap
    np.testing.assert_array_equal(obs[19], first.obs)  # restarted from the first state
    np.testing.assert_array_equal(obs[39], first.obs)

    def our_roll(state, a):
        state = jax.vmap(env.step)(state, 2.0 * a)
        return state, state.reward

    ours_first = jax.vmap(env.reset)(keys)
    expected = jnp.concatenate([jax.lax.scan(our_roll, ours_first, actions[i:i + 20])[1] for i in (0, 20, 40)])
    # Two programs fuse multiply-adds differently; float32 Pendulum runs drift apart by ~1e-6 per
    # 20 steps (tests/test_classic.py measures it), far below a swapped or shifted step.
    np.testing.assert_allclose(reward, expected, rtol=1e-5, atol=1e-5)


def test_to_brax_with_time_limit_under_episode_wrapper_raises():
    wrapped = brax_training.wrap(brax_compat.to_brax(Pendulum(), time_limit=True), episode_length=200)
    state = wrapped.reset(jax.random.split(jax.random.PRNGKey(0), 2))
    with pytest.raises(ValueError, match="would read our time limit as a termination"):
        wrapped.step(state, jnp.zeros((2, 1)))


# ---- ours -> brax: brax's SAC learns our Pendulum -----------------------------------------------


def _pendulum_returns(policies, keys) -> list[np.ndarray]:
    """Returns of one 200-step Pendulum episode per key under each of `policies`, `policy(obs (N, 3))
    -> torque (N, 1)`, from the same start states; one compiled program for all of them."""
    env = Pendulum()

    def returns(keys):
        start = jax.vmap(env.reset)(keys)
        out = []
        for policy in policies:

            def body(state, _, policy=policy):
                state = jax.vmap(env.step)(state, policy(state.obs))
                return state, state.reward

            out.append(jax.lax.scan(body, start, None, length=env.spec.max_steps)[1].sum(0))
        return out

    return [np.asarray(r) for r in jax.jit(returns)(keys)]


def test_brax_sac_learns_our_pendulum_swing_up():
    from brax.training.agents.sac import networks as sac_networks
    from brax.training.agents.sac import train as sac

    env = Pendulum()
    with brax_compat.jax_compat_for_brax_trainers():
        make_policy, params, metrics = sac.train(
            brax_compat.to_brax(env), num_timesteps=8192, episode_length=env.spec.max_steps, num_envs=8,
            num_eval_envs=16, num_evals=1, learning_rate=1e-3, discounting=0.99, batch_size=128,
            min_replay_size=1000, grad_updates_per_step=8, seed=0,
            network_factory=functools.partial(sac_networks.make_sac_networks, hidden_layer_sizes=(64, 64)),
        )
    assert all(math.isfinite(float(v)) for v in metrics.values())
    # Our own check of the returned policy on held-out start states, in our env directly.
    policy = make_policy(params, deterministic=True)
    greedy = jax.jit(lambda obs: 2.0 * policy(obs, jax.random.PRNGKey(0))[0])  # brax's [-1, 1] -> N m
    keys = jax.random.split(jax.random.key(123), 32)
    trained, zero = _pendulum_returns([greedy, jnp.zeros_like], keys)
    # Measured: about -155 (seeds 0-2) against -1199 without torque; -200 is Pendulum's "solved".
    assert trained.mean() > -300.0, (trained.mean(), zero.mean())
    assert trained.mean() > zero.mean() + 400.0, (trained.mean(), zero.mean())


# ---- brax -> ours ------------------------------------------------------------------------------


def _tree_where(cond, x, y):
    return jax.tree.map(lambda u, v: jnp.where(cond, u, v), x, y)


def test_from_brax_steps_as_brax_inverted_pendulum():
    """300 random actions: obs, reward and physics as brax's env stepped directly from our start
    states, terminated = brax's done, truncated on our step 6; both restart on either."""
    env = envs_mjx.make("brax:inverted_pendulum", max_steps=6)
    brax_env = env.brax_env
    first = jax.jit(env.reset)(jax.random.key(0))  # brax's pipeline run op by op takes seconds
    assert first.obs.shape == (4,) and np.all(np.abs(first.obs) <= 0.01)  # brax's reset noise

    def body(carry, xs):
        ours, theirs, t_episode = carry
        action, key = xs
        ours = env.step(ours, action)
        theirs = brax_env.step(theirs, action)
        theirs = theirs.replace(reward=jnp.float32(theirs.reward))  # brax's Python float, for the carry
        t_episode = t_episode + 1
        out = (ours.obs, theirs.obs, ours.reward, theirs.reward, ours.terminated, theirs.done, ours.truncated,
               t_episode, ours.metrics["success"], ours.physics.pipeline_state, theirs.pipeline_state)
        ended = ours.terminated | ours.truncated
        fresh = env.reset(key)
        carry = (_tree_where(ended, fresh, ours), _tree_where(ended, fresh.physics, theirs),
                 jnp.where(ended, 0, t_episode))
        return carry, out

    xs = (jax.random.uniform(jax.random.key(1), (300, 1), jnp.float32, -1.0, 1.0),
          jax.random.split(jax.random.key(2), 300))
    roll = jax.jit(lambda: jax.lax.scan(body, (first, first.physics, jnp.int32(0)), xs)[1])
    obs, brax_obs, reward, brax_reward, terminated, brax_done, truncated, t_episode, success, pipe, brax_pipe = roll()
    np.testing.assert_array_equal(obs, brax_obs)
    np.testing.assert_array_equal(reward, brax_reward)
    np.testing.assert_array_equal(reward, 1.0)
    np.testing.assert_array_equal(terminated, brax_done > 0)
    np.testing.assert_array_equal(truncated, t_episode >= 6)
    np.testing.assert_array_equal(success, truncated & ~terminated)  # survived the time limit
    jax.tree.map(np.testing.assert_array_equal, pipe, brax_pipe)
    terminations, truncations = int(terminated.sum()), int((truncated & ~terminated).sum())
    assert terminations >= 10 and truncations >= 10, (terminations, truncations)


def _episode_lengths(env, policy, policy_state, keys, uniform) -> np.ndarray:
    """Length of one episode per key, each from its own start state and run to its termination or
    the env's time limit: under uniform random actions in [-1, 1] where `uniform` (a bool per key),
    else under `policy(policy_state, obs (1, d)) -> (1, d)`. One compiled program for both."""

    def episode_length(policy_state, key, uniform):
        key_reset, key = jax.random.split(key)

        def body(carry):
            state, length, key = carry
            key, key_action = jax.random.split(key)
            action = jnp.where(uniform, jax.random.uniform(key_action, (1,), jnp.float32, -1.0, 1.0),
                               policy(policy_state, state.obs[None])[0])
            return env.step(state, action), length + 1, key

        carry = (env.reset(key_reset), jnp.int32(0), key)
        return jax.lax.while_loop(lambda c: ~(c[0].terminated | c[0].truncated), body, carry)[1]

    # One episode after another, unbatched: brax's pipeline compiles faster for one example than
    # vmapped, and the random episodes are short.
    run = jax.jit(lambda s, k, u: jax.lax.map(lambda xs: episode_length(s, *xs), (k, u)))
    return np.asarray(run(policy_state, keys, uniform))


# 32 768 env steps: at half that, seeds 0-3 reached greedy lengths 88 / 330 / 1000 / 1000 on an AMD
# EPYC CPU, so the test passed or failed with the machine's floating point; at 32 768
# seeds 0-5 all balance for the whole 1000 steps, seed 4 the latest, 2 chunks before the end.
TD3_OVERRIDES = (
    'env.name="brax:inverted_pendulum"', 'agent.algo="td3"', "agent.hidden=[64, 64]", "agent.gamma=0.99",
    "agent.max_grad_norm=0.0", 'replay.kind="uniform"', "replay.capacity=50000", "replay.batch_size=128",
    "explore.noise_std=0.2", "train.num_envs=8", "train.total_env_steps=32768", "train.chunk_env_steps=4096",
    "train.learning_starts=500", "train.updates_per_train=8",
)


def test_our_td3_balances_brax_inverted_pendulum():
    cfg = config.load(None, TD3_OVERRIDES)
    env = envs_mjx.make(cfg.env.name, **cfg.env_params)
    agent, hparams = make_agent(cfg, env.spec)
    trainer = make_train(env, agent, cfg)

    def train(key, hparams):
        # `trainer.train` less the greedy check after each chunk: the same run, key for key (each
        # chunk still draws its check's key). The trained policy is checked after the run by the
        # program that also runs the random episodes, so brax's pipeline compiles once for both.
        def chunk(state, _):
            return trainer.run_iterations(state, hparams)[0], None

        return jax.lax.scan(chunk, trainer.init(key, hparams), None, length=cfg.train.num_chunks)[0].agent

    agent_state = jax.jit(train)(jax.random.key(cfg.train.seed), hparams)
    greedy, random = 10, 64  # episodes; a greedy one lasts at most 1000 steps
    uniform = np.arange(greedy + random) >= greedy
    lengths = _episode_lengths(env, trainer.greedy_policy, agent_state,
                               jax.random.split(jax.random.key(5), greedy + random), uniform)
    greedy_length, random_length = float(lengths[~uniform].mean()), float(lengths[uniform].mean())
    assert random_length < 20.0, random_length
    assert greedy_length >= 10 * random_length and greedy_length >= 200.0, (greedy_length, random_length)
