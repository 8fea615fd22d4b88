"""Imitation pre-training: the loss against hand-worked values, the pre-trained greedy policy against
ExplorerBot's hand-coded teacher on held-out teacher states, and the hook in `Trainer.init` (off:
the same initial state as without it; on: only the agent changes, its target set to the params)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxrl_robots import config, imitation
from jaxrl_robots.config import ConfigError
from jaxrl_robots.run import build

EXPERIMENT = "experiments/explorer_dqn.toml"
SMALL = ["train.num_envs=64", "replay.capacity=1024", "train.chunk_env_steps=1024", "train.total_env_steps=1024"]


class _Linear:
    """A stand-in agent whose Q-values are obs @ params (enough for `imitation_loss`)."""

    max_grad_norm = 0.0

    def q_values(self, params, obs):
        return obs @ params


def test_imitation_loss_is_the_cross_entropy_of_softmax_q_against_the_teacher():
    # Row 0: Q = (2, 0, 0), teacher 0, argmax agrees; row 1: Q = (0, 1, 3), teacher 1, argmax is 2.
    params = jnp.eye(3)
    obs = jnp.array([[2.0, 0.0, 0.0], [0.0, 1.0, 3.0]])
    loss, agree = imitation.imitation_loss(_Linear(), params, obs, jnp.array([0, 1]))
    row0 = -(2.0 - math.log(math.exp(2.0) + 2.0))
    row1 = -(1.0 - math.log(1.0 + math.exp(1.0) + math.exp(3.0)))
    assert float(loss) == pytest.approx((row0 + row1) / 2, rel=1e-6)
    assert float(agree) == 0.5


def test_pretrained_greedy_policy_matches_the_teacher_on_held_out_states():
    """2000 steps on 64 envs x 100 teacher steps (keys 1, 2), held out: 64 envs x 100 steps from key 3.
    Measured: greedy agreement 0.98 overall, 0.89 on the states where the teacher turns (7 % of them;
    always driving forward would agree on 0.93 overall and 0 there); the untrained net 0.07."""
    cfg = config.load(EXPERIMENT, SMALL)
    trainer, _ = build(cfg)
    agent, env = trainer.agent, trainer.env
    teacher = imitation.teacher_of(env)
    settings = config.ImitationConfig(steps=2000, rollout_steps=100, batch_size=256, lr=2e-3)

    def run(key):
        state = agent.init(key)
        fitted, losses = imitation.pretrain(env, teacher, agent, state, jax.random.key(1), settings, 64)
        held_out = imitation.collect(env, teacher, jax.random.key(3), 64, 100)
        return agent.greedy(fitted, held_out.obs), agent.greedy(state, held_out.obs), held_out.action, losses

    greedy, untrained, teacher_action, losses = jax.device_get(jax.jit(run)(jax.random.key(0)))
    turning = teacher_action != 0
    forward_rate = 1.0 - turning.mean()
    assert 0.02 < turning.mean() < 0.2  # the teacher mostly drives forward, and turns often enough to test
    agreement = np.mean(greedy == teacher_action)
    assert agreement > 0.95 and agreement > forward_rate + 0.02
    assert np.mean(greedy[turning] == teacher_action[turning]) > 0.7
    assert np.mean(untrained == teacher_action) < 0.5
    assert np.mean(losses[-100:]) < 0.25 * losses[0]


@pytest.fixture(scope="module")
def initial_states():
    """Trainer.init of the headline (small buffer) with imitation off and on (10 steps), same key,
    both in one program (the two share everything but the pre-training)."""
    built = {}
    for steps in (0, 10):
        cfg = config.load(EXPERIMENT, [*SMALL, f"imitation.steps={steps}", "imitation.rollout_steps=4",
                                       "imitation.batch_size=32"])
        built[steps] = build(cfg)
    init_both = jax.jit(lambda key, hps: {steps: built[steps][0].init(key, hp) for steps, hp in hps.items()})
    states = jax.device_get(init_both(jax.random.key(7), {steps: hparams for steps, (_, hparams) in built.items()}))
    return {steps: (trainer, states[steps]) for steps, (trainer, _) in built.items()}


def _raw(x):
    return jax.random.key_data(x) if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key) else x


def _equal(a, b) -> bool:
    leaves_a, leaves_b = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(leaves_a) == len(leaves_b) and all(
        np.array_equal(_raw(x), _raw(y)) for x, y in zip(leaves_a, leaves_b, strict=True))


def test_imitation_off_initialises_as_without_it(initial_states):
    """Off, the agent is `agent.init` of the first of three sub-keys, as before the hook."""
    trainer, state = initial_states[0]
    key_agent, _, key_run = jax.random.split(jax.random.key(7), 3)
    assert _equal(state.agent, jax.device_get(trainer.agent.init(key_agent)))
    assert np.array_equal(jax.random.key_data(state.key), jax.random.key_data(key_run))


def test_imitation_on_changes_only_the_agent_and_starts_q_learning_from_it(initial_states):
    (_, off), (_, on) = initial_states[0], initial_states[10]
    assert _equal(on.env_state, off.env_state) and _equal(on.replay, off.replay)
    assert not _equal(on.agent.params, off.agent.params)
    assert _equal(on.agent.target_params, on.agent.params)
    assert int(on.agent.updates) == 0 and int(on.agent.opt_state.count) == 0


def test_imitation_without_a_teacher_is_a_config_error():
    cfg = config.load("experiments/cartpole_dqn.toml", ["imitation.steps=10"])
    with pytest.raises(ConfigError, match=r"^imitation.steps = 10: env 'cartpole' has no teacher"):
        build(cfg)


def test_margin_loss_without_a_teacher_is_a_config_error():
    cfg = config.load("experiments/cartpole_dqn.toml", ["imitation.margin_weight=1.0"])
    with pytest.raises(ConfigError, match=r"^imitation.margin_weight = 1.0: env 'cartpole' has no teacher"):
        build(cfg)


# A short Panda run: 1 040 updates of 256 from the 640th env step to the 4 800th.
PANDA_SHORT = ["train.num_envs=64", "replay.capacity=8192", "replay.win_capacity=2048", "train.chunk_env_steps=4800",
               "train.total_env_steps=4800", "train.learning_starts=640", "train.updates_per_train=16",
               "train.eval_envs=2", "explore.eps_decay_steps=4800"]


def test_q_learning_with_the_margin_loss_learns_the_panda_teachers_moves():
    """Greedy agreement with the Panda teacher on 64 envs x 50 held-out teacher states (key 3) after
    the short run of experiments/panda_ddqn_her_margin.toml: measured 0.27 (0.27 with margin 0.5 too),
    against 0.09 for the same run without it (one action in 12: 0.08). So the loop hands the
    learner the teacher's actions at the replayed states, mostly exploration's, not the teacher's."""
    cfg = config.load("experiments/panda_ddqn_her_margin.toml", PANDA_SHORT)
    trainer, hparams = build(cfg)
    teacher = imitation.teacher_of(trainer.env)

    def run(key):
        state, _ = trainer.train(key, hparams)
        held_out = imitation.collect(trainer.env, teacher, jax.random.key(3), 64, 50)
        return trainer.agent.greedy(state.agent, held_out.obs), held_out.action

    greedy, teacher_action = jax.device_get(jax.jit(run)(jax.random.key(0)))
    assert np.mean(greedy == teacher_action) > 0.18
