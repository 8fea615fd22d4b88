"""Potential-based reward shaping (`agent.shaping`): the bonus on sampled batches, its telescoping
over an episode, and the config checks."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs_mjx.panda import PandaReach, PandaReachConfig, forward_kinematics
from jaxrl_robots import config
from jaxrl_robots.config import ConfigError
from jaxrl_robots.replay import Transition
from jaxrl_robots.run import build

SHORT_PANDA = ["train.num_envs=4", "train.total_env_steps=400", "train.chunk_env_steps=400",
               "replay.capacity=400", "replay.win_capacity=400", "replay.batch_size=8", "train.eval_envs=2",
               'env.params.observation="direction"']


@pytest.mark.parametrize("observation", ["joints", "direction"])
def test_panda_potential_is_minus_the_flange_to_target_distance(observation):
    env = PandaReach(PandaReachConfig(observation=observation))
    q = jnp.asarray([[0.1, -0.3, 0.2, -1.0, 0.4, 0.9, 0.0], [0.5, 0.2, -0.4, -0.8, 0.1, 0.3, 0.0]])
    target = jnp.asarray([[0.3, 0.2, 0.5], [-0.2, 0.4, 0.7]])
    flange = forward_kinematics(q)
    obs = jax.vmap(env._observe)(q, target, flange)
    expected = -np.linalg.norm(np.asarray(flange) - np.asarray(target), axis=-1)
    np.testing.assert_allclose(env.potential(obs), expected, atol=1e-5)


def test_shaped_batch_adds_gamma_d_phi_next_minus_phi():
    scale, gamma = 10.0, 0.98
    overrides = SHORT_PANDA + [f"agent.shaping={scale}", f"agent.gamma={gamma}"]
    cfg = config.load("experiments/panda_ddqn_her.toml", overrides)
    trainer, hparams = build(cfg)
    env = trainer.env.env
    state = jax.vmap(env.reset)(jax.random.split(jax.random.key(0), 4))
    after = jax.vmap(env.step)(state, jnp.asarray([0, 3, 5, 11]))
    batch = Transition(obs_tm1=state.obs, action=jnp.zeros((4,), jnp.int32),
                       reward_t=jnp.asarray([0.0, 1.0, -1.0, 0.0]), obs_t=after.obs,
                       discount_t=jnp.asarray([1.0, 0.0, 0.0, 1.0]))
    distance_tm1 = np.linalg.norm(np.asarray(forward_kinematics(state.physics) - state.info.target), axis=-1)
    distance_t = np.linalg.norm(np.asarray(forward_kinematics(after.physics) - after.info.target), axis=-1)
    discount = np.asarray(batch.discount_t)
    expected = np.asarray(batch.reward_t) + gamma * discount * scale * -distance_t + scale * distance_tm1
    shaped = trainer.shaped(batch, hparams)
    np.testing.assert_allclose(shaped.reward_t, expected, atol=1e-4)
    np.testing.assert_array_equal(shaped.discount_t, batch.discount_t)
    np.testing.assert_array_equal(shaped.obs_t, batch.obs_t)


def test_shaped_return_of_an_episode_is_its_return_minus_the_first_potential():
    # Ng et al. 1999: with the last state at potential 0, sum_t gamma^t F_t telescopes to -Phi(s_0),
    # whatever the actions, so every policy's value moves by the same Phi(s_0).
    scale, gamma, steps = 10.0, 0.98, 30
    overrides = SHORT_PANDA + [f"agent.shaping={scale}", f"agent.gamma={gamma}", "env.params.timeout_steps=30"]
    cfg = config.load("experiments/panda_ddqn_her.toml", overrides)
    trainer, hparams = build(cfg)
    env = trainer.env.env
    state = env.reset(jax.random.key(1))
    first_obs = state.obs
    actions = jax.random.randint(jax.random.key(2), (steps,), 0, 12)
    plain, shaped = 0.0, 0.0
    for t in range(steps):
        after = env.step(state, actions[t])
        ended = bool(after.terminated)
        batch = Transition(obs_tm1=state.obs[None], action=actions[t][None], reward_t=after.reward[None],
                           obs_t=after.obs[None], discount_t=jnp.asarray([0.0 if ended else 1.0]))
        plain += gamma ** t * float(after.reward)
        shaped += gamma ** t * float(trainer.shaped(batch, hparams).reward_t[0])
        state = after
        if ended:
            break
    assert ended  # the timeout ends it at the latest
    assert shaped == pytest.approx(plain - scale * float(env.potential(first_obs)), abs=1e-4)


def test_shaping_refuses_what_it_cannot_shape():
    with pytest.raises(ConfigError, match="agent.shaping"):
        config.load("experiments/panda_ddqn_strict.toml", ["agent.shaping=-1"])
    with pytest.raises(ConfigError, match="agent.shaping"):
        config.load("experiments/panda_ddqn_strict.toml", ["agent.shaping=1", "replay.n_step=3"])
    with pytest.raises(ConfigError, match="no potential"):
        build(config.load("experiments/cartpole_dqn.toml", ["agent.shaping=1"]))

