"""Imitation pre-training of a Q-network on an env's demonstrations (seeds/004, section "Learning to
Navigate with the Camera").

An env may offer a teacher through an optional method `demonstration_policy()`
(`protocols.TeacherEnv`), which returns a
batched `policy(obs (N, *obs_shape)) -> (N,) int32` in its own discrete action space (ExplorerBot:
the hand-coded controller mapped to the nearest action). The teacher drives N envs for
`rollout_steps` iterations under `lax.scan`; its (observation, action) pairs are the data. Then
`steps` Adam steps on uniform minibatches minimise the paper's imitation loss

    L = -<onehot(a_t), log softmax(Q(s_t, .))>,

the Q-values read as logits (C51: the means of its distributions). Q-learning starts from the
fitted params with the target network set to them, a fresh Adam state and the update counter at 0,
so the target schedule and the optimiser's bias correction run as from any other initialisation.
The demonstrations are not put in the replay buffer: the paper's method is the initialisation only.

Everything here is pure and batched; nothing names a robot. `pretrain` is what `Trainer.init`
runs when `imitation.steps > 0` (a hook of `hooks.make_hooks`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from envs_mjx.core import pytree_dataclass, step_batch
from jaxrl_robots import optim
from jaxrl_robots.config import ImitationConfig
from jaxrl_robots.protocols import TeacherEnv, find_env

Teacher = Callable[[jax.Array], jax.Array]


@pytree_dataclass
class Demonstrations:
    """Teacher roll-outs flattened over time and envs: M = rollout_steps * num_envs pairs."""

    obs: jax.Array  # (M, *obs_shape) float32, the observation the teacher acted on
    action: jax.Array  # (M,) int32, the teacher's action there


def teacher_of(env: Any) -> Teacher | None:
    """The env's teacher (its `demonstration_policy()`), looking through wrappers' `.env`; None if none."""
    teacher_env = find_env(env, TeacherEnv)
    return None if teacher_env is None else teacher_env.demonstration_policy()


def collect(env: Any, teacher: Teacher, key: jax.Array, num_envs: int, rollout_steps: int) -> Demonstrations:
    """Roll the teacher out in `num_envs` auto-resetting envs for `rollout_steps` iterations.

    `env` must restart its episodes itself (an `AutoReset`). Returns M = rollout_steps * num_envs
    pairs, time-major.
    """
    state = jax.vmap(env.reset)(jax.random.split(key, num_envs))

    def body(state, _):
        action = teacher(state.obs)
        return step_batch(env, state, action), (state.obs, action)

    _, (obs, action) = jax.lax.scan(body, state, None, length=rollout_steps)
    return Demonstrations(obs=obs.reshape((-1,) + obs.shape[2:]), action=action.reshape(-1).astype(jnp.int32))


def imitation_loss(agent: Any, params: Any, obs: jax.Array, action: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Mean cross-entropy of softmax(Q(obs)) against one-hot(action), and the greedy agreement.

    obs: (B, *obs_shape); action: (B,) int32. Returns () float32 loss and () float32 fraction of
    rows whose argmax Q is the teacher's action (ties to the lower index, as `agent.greedy`).
    """
    logits = agent.q_values(params, obs)
    log_probs = jax.nn.log_softmax(logits, axis=-1)
    cross_entropy = -jnp.take_along_axis(log_probs, action[:, None], axis=-1)[:, 0]
    agree = jnp.argmax(logits, axis=-1) == action
    return jnp.mean(cross_entropy), jnp.mean(agree.astype(jnp.float32))


def fit(
    agent: Any, params: Any, demos: Demonstrations, key: jax.Array, steps: int, batch_size: int, lr: float
) -> tuple[Any, jax.Array]:
    """`steps` Adam steps of `imitation_loss` on minibatches drawn uniformly (with replacement).

    Gradients are clipped to the agent's `max_grad_norm` (0: not). Returns the params and the
    (steps,) float32 loss of each minibatch before its step.
    """
    size = demos.action.shape[0]
    clip = agent.agent.max_grad_norm if agent.agent.max_grad_norm > 0 else None

    def loss_fn(p, obs, action):
        return imitation_loss(agent, p, obs, action)[0]

    def body(carry, key_batch):
        p, opt_state = carry
        index = jax.random.randint(key_batch, (batch_size,), 0, size)
        loss, grads = jax.value_and_grad(loss_fn)(p, demos.obs[index], demos.action[index])
        p, opt_state = optim.adam_update(grads, opt_state, p, jnp.asarray(lr, jnp.float32), max_grad_norm=clip)
        return (p, opt_state), loss

    (params, _), losses = jax.lax.scan(body, (params, optim.init_adam(params)), jax.random.split(key, steps))
    return params, losses


def pretrain(
    env: Any, teacher: Teacher, agent: Any, agent_state: Any, key: jax.Array, settings: ImitationConfig, num_envs: int
) -> tuple[Any, jax.Array]:
    """Collect the teacher's demonstrations, fit the Q-network to them, and restart Q-learning there.

    agent_state: a DQN state (`params`, `target_params`, `opt_state`, `updates`). Returns the new
    state (target = params, fresh Adam, 0 updates) and the (settings.steps,) minibatch losses.
    """
    key_rollout, key_fit = jax.random.split(key)
    demos = collect(env, teacher, key_rollout, num_envs, settings.rollout_steps)
    params, losses = fit(agent, agent_state.params, demos, key_fit, settings.steps, settings.batch_size, settings.lr)
    state = dataclasses.replace(agent_state, params=params, target_params=params, opt_state=optim.init_adam(params),
                                updates=jnp.zeros_like(agent_state.updates))
    return state, losses
