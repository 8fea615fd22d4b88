"""`agent.obs_features`: a learner that reads only the first k observation features.

The networks' weights on the other features start at 0 and must stay exactly 0 through training
(the replay holds those features as 0, so their gradient and Adam's step are 0), the greedy policy
must not depend on them, and a sweep over k must give each member what a single run with that k
gives. Small Pendulum (TD3, DDPG) and CartPole (DQN) runs, all cases in one compiled program.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxrl_robots import config, nets, sweep
from jaxrl_robots.config import ConfigError
from jaxrl_robots.run import build

TINY = ["replay.capacity=2000", "replay.batch_size=32", "train.num_envs=4", "train.total_env_steps=800",
        "train.chunk_env_steps=400", "train.learning_starts=200", "train.eval_envs=2", "train.eval_episodes=1"]
# (name, overrides, features kept): every first-layer shape the agents have, each in one run.
CASES = {
    "td3_branched_actor_joint_critic": (["env.name=pendulum", "agent.algo=td3", "agent.hidden=[16, 16]",
                                         "ddpg.actor_branch_layer=1", "ddpg.critic_action_layer=0"], 2),
    "ddpg_split_critic": (["env.name=pendulum", "agent.algo=ddpg", "agent.hidden=[16, 16]",
                           "ddpg.critic_action_layer=1"], 1),
    "dqn": (["env.name=cartpole", "agent.algo=dqn", "agent.hidden=[16]"], 3),
    # the other replay paths (an n-step window, priorities) and layer norm after the first layer
    "d4pg_nstep_prioritized_layer_norm": (["env.name=pendulum", "agent.algo=d4pg", "agent.hidden=[16, 16]",
                                           "agent.layer_norm=true", "replay.kind=prioritized", "replay.n_step=3"], 2),
}
ATOL = 1e-5


def first_layers(agent_state) -> list[tuple[str, np.ndarray]]:
    """(name, (fan_in, out) weights) of every layer that reads the observation, online and target."""
    out = []
    for field in ("params", "target_params", "actor", "target_actor"):
        if hasattr(agent_state, field):
            net = getattr(agent_state, field)
            layer = net["trunk"][0] if isinstance(net, dict) else net[0]
            out.append((field, np.asarray(layer["w"])))
    for field in ("critics", "target_critics"):
        for i, critic in enumerate(getattr(agent_state, field, ())):
            layer = critic["obs"] if isinstance(critic, dict) else critic[0]
            out.append((f"{field}[{i}]", np.asarray(layer["w"])))
    return out


@pytest.fixture(scope="module")
def every_case() -> dict:
    """name: (config, trainer, k, initial state, trained state) of every case. The initial states and
    the trained ones come from one program (train starts from that same init), all cases' together:
    XLA compiles what the runs share once."""
    built = {}
    for name, (overrides, k) in CASES.items():
        cfg = config.load(None, [*TINY, *overrides, f"agent.obs_features={k}"])
        built[name] = (cfg, k, *build(cfg))

    def start_and_train(key, hparams):
        return {name: (trainer.init(key, hparams[name]), trainer.train(key, hparams[name])[0])
                for name, (_, _, trainer, _) in built.items()}

    states = jax.jit(start_and_train)(jax.random.key(0), {name: case[3] for name, case in built.items()})
    return {name: (cfg, trainer, k, *states[name]) for name, (cfg, k, trainer, _) in built.items()}


@pytest.fixture(scope="module", params=list(CASES))
def trained(request, every_case):
    return every_case[request.param]


# ---- the first layer ---------------------------------------------------------------------------

# A layer drawn, and a first layer restricted, as one program per shape rather than op by op.
init_layer = jax.jit(lambda key, fan_in, fan_out: nets.init_mlp(key, (fan_in, fan_out))[0], static_argnums=(1, 2))
restrict_inputs = jax.jit(nets.restrict_inputs, static_argnames="num_obs")


def test_restrict_inputs_zeroes_the_hidden_rows_and_rescales_the_rest():
    layer = init_layer(jax.random.key(1), 7, 3)  # 5 observation features, then 2 action inputs
    got = restrict_inputs(layer, jnp.float32(3), num_obs=5)
    np.testing.assert_array_equal(np.asarray(got["w"][3:5]), 0.0)
    scale = np.sqrt(7 / 5)
    np.testing.assert_allclose(np.asarray(got["w"][:3]), np.asarray(layer["w"][:3]) * scale, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(got["w"][5:]), np.asarray(layer["w"][5:]) * scale, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(got["b"]), np.asarray(layer["b"]) * scale, rtol=1e-6)


def test_restrict_inputs_to_all_features_is_the_identity():
    layer = init_layer(jax.random.key(2), 6, 4)
    got = restrict_inputs(layer, jnp.float32(6), num_obs=6)
    for name in ("w", "b"):
        np.testing.assert_array_equal(np.asarray(got[name]), np.asarray(layer[name]))


@settings(max_examples=8, deadline=None)  # each example is a new shape, so a new compile
@given(num_obs=st.integers(2, 40), hidden=st.integers(1, 39), extra=st.integers(0, 3))
def test_restricted_weights_are_drawn_as_for_the_smaller_fan_in(num_obs, hidden, extra):
    """Uniform(-1/sqrt(fan_in'), 1/sqrt(fan_in')) for fan_in' = fan_in - hidden: every weight within
    the bound, and the largest near it (2048 draws per input row)."""
    hidden = min(hidden, num_obs - 1)
    fan_in = num_obs + extra
    layer = init_layer(jax.random.key(num_obs * 100 + hidden), fan_in, 2048)
    got = np.asarray(restrict_inputs(layer, jnp.float32(num_obs - hidden), num_obs=num_obs)["w"])
    kept = np.delete(got, np.arange(num_obs - hidden, num_obs), axis=0)
    bound = 1.0 / np.sqrt(fan_in - hidden)
    assert np.max(np.abs(kept)) <= bound * (1 + 1e-6)
    assert np.max(np.abs(kept)) >= 0.99 * bound


# ---- a whole run -------------------------------------------------------------------------------


def test_hidden_feature_weights_start_and_stay_at_zero(trained):
    _, _, k, start, state = trained
    before, after = first_layers(start.agent), first_layers(state.agent)
    assert len(after) >= 2
    obs_dim = state.env_state.obs.shape[-1]
    for (name, w0), (_, w1) in zip(before, after, strict=True):
        np.testing.assert_array_equal(w0[k:obs_dim], 0.0, err_msg=f"{name} at init")
        np.testing.assert_array_equal(w1[k:obs_dim], 0.0, err_msg=f"{name} after training")
    (_, initial), (_, online) = before[0], after[0]  # the Q-network's or the actor's
    assert np.max(np.abs(online[:k] - initial[:k])) > 1e-4  # the visible weights did train


def test_greedy_policy_ignores_the_hidden_features(trained):
    _, trainer, k, _, state = trained
    obs = state.env_state.obs
    noise = jax.random.normal(jax.random.key(3), obs.shape, obs.dtype) * 10.0
    changed = obs.at[:, k:].add(noise[:, k:])
    greedy = jax.jit(trainer.agent.greedy)  # one program for both calls
    np.testing.assert_array_equal(np.asarray(greedy(state.agent, obs)), np.asarray(greedy(state.agent, changed)))


@pytest.mark.parametrize("trained", ["td3_branched_actor_joint_critic"], indirect=True)
def test_a_swept_obs_features_member_equals_a_single_run(trained):
    """The base config at all features, swept to k and 0 in one program: member 0 is the run with
    k, and member 1 (all features) reads the ones member 0 does not. (TD3's case only: the sweep's
    side is the same for every agent, the agents' side is checked in each case above.)"""
    cfg, _, k, _, state = trained
    base = config.replace(cfg, agent={"obs_features": 0})
    members = sweep.members(base, [0], {"agent.obs_features": [k, 0]})
    with pytest.raises(ConfigError, match="program_config"):  # a program without the masking
        sweep.stack_inputs(base, build(base)[1], members)
    program = sweep.program_config(base, members)
    assert program.agent.obs_features == k
    trainer, hparams = build(program)
    keys, stacked = sweep.stack_inputs(program, hparams, members)
    result = sweep.run_sweep(trainer, keys, stacked, mesh=sweep.member_mesh(jax.devices()[:1]))
    want = getattr(state.agent, trainer.agent.policy_field)
    for got, ref in zip(jax.tree.leaves(result.params), jax.tree.leaves(want), strict=True):
        np.testing.assert_allclose(got[0], np.asarray(ref), atol=ATOL, rtol=ATOL)
    w = (result.params["trunk"][0] if isinstance(result.params, dict) else result.params[0])["w"]  # (2, fan_in, out)
    assert np.all(w[0, k:] == 0.0) and np.any(w[1, k:] != 0.0)


# ---- bad input ---------------------------------------------------------------------------------


def test_more_features_than_the_env_has_is_refused():
    cfg = config.load(None, [*TINY, "env.name=cartpole", "agent.obs_features=5"])
    with pytest.raises(ConfigError, match="obs_features = 5.*4 observation features"):
        build(cfg)


def test_a_sweep_member_with_too_many_features_is_refused():
    cfg = config.load(None, [*TINY, "env.name=cartpole"])
    members = sweep.members(cfg, [0], {"agent.obs_features": [2, 9]})
    with pytest.raises(ConfigError, match="obs_features = 9"):
        sweep.train_sweep(cfg, members, None)


@pytest.mark.parametrize(("overrides", "message"), [
    (["agent.obs_features=-1"], "agent.obs_features.*>= 0"),
    (["agent.obs_features=2", "imitation.steps=10"], "imitation.steps.*0 when agent.obs_features is set")])
def test_bad_obs_features_settings_are_refused(overrides, message):
    with pytest.raises(ConfigError, match=message):
        config.load(None, [*TINY, "env.name=cartpole", *overrides])
