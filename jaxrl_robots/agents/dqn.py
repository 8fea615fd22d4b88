"""DQN and Double DQN on one agent; the target rule is picked by config.

Q(s, .) is an MLP obs -> (num_actions,). One gradient update minimises the Huber or squared TD
error of a uniform batch against a target network, then updates the target (hard copy every
`target_period` updates, or Polyak averaging with `tau`).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from envs_mjx.core import Discrete, EnvSpec, pytree_dataclass
from jaxrl_robots import explore, nets, optim
from jaxrl_robots.config import Config, ConfigError
from jaxrl_robots.replay import Transition


@pytree_dataclass
class DQNHParams:
    """Hyper-parameters a sweep may vary: each a () float32 array (or a batch of them under vmap)."""

    lr: jax.Array
    gamma: jax.Array
    tau: jax.Array
    eps_start: jax.Array
    eps_end: jax.Array
    eps_decay_steps: jax.Array


@pytree_dataclass
class DQNState:
    params: nets.Params
    target_params: nets.Params
    opt_state: optim.AdamState
    updates: jax.Array  # () int32, gradient updates so far


def q_learning_target(q_t_target: jax.Array, r_t: jax.Array, discount_t: jax.Array, gamma: jax.Array) -> jax.Array:
    """DQN target r + gamma d max_a Q_target(s', a). q_t_target: (B, A); r_t, discount_t: (B,)."""
    return r_t + gamma * discount_t * jnp.max(q_t_target, axis=-1)


def double_q_learning_target(
    q_t_target: jax.Array, q_t_online: jax.Array, r_t: jax.Array, discount_t: jax.Array, gamma: jax.Array
) -> jax.Array:
    """Double DQN target (van Hasselt et al. 2016): the online net picks a', the target net values it."""
    a_t = jnp.argmax(q_t_online, axis=-1)
    value_t = jnp.take_along_axis(q_t_target, a_t[:, None], axis=-1)[:, 0]
    return r_t + gamma * discount_t * value_t


def td_loss(td: jax.Array, kind: str, huber_delta: float) -> jax.Array:
    """Mean over the batch of 0.5 td^2 ("mse") or the Huber loss with `huber_delta` ("huber")."""
    if kind == "mse":
        return jnp.mean(0.5 * jnp.square(td))
    abs_td = jnp.abs(td)
    quadratic = jnp.minimum(abs_td, huber_delta)
    return jnp.mean(0.5 * jnp.square(quadratic) + huber_delta * (abs_td - quadratic))


@dataclasses.dataclass(frozen=True)
class DQN:
    """Static settings of the agent (shapes and code paths); see `make_dqn`."""

    obs_dim: int
    num_actions: int
    hidden: tuple[int, ...]
    layer_norm: bool
    double: bool
    loss: str
    huber_delta: float
    max_grad_norm: float
    target_update: str
    target_period: int

    def init(self, key: jax.Array) -> DQNState:
        params = nets.init_mlp(key, (self.obs_dim, *self.hidden, self.num_actions), self.layer_norm)
        return DQNState(
            params=params,
            target_params=params,
            opt_state=optim.init_adam(params),
            updates=jnp.zeros((), jnp.int32),
        )

    def q_values(self, params: nets.Params, obs: jax.Array) -> jax.Array:
        """(..., obs_dim) -> (..., num_actions)."""
        return nets.apply_mlp(params, obs)

    def greedy(self, state: DQNState, obs: jax.Array) -> jax.Array:
        """Greedy actions: (N, obs_dim) -> (N,) int32."""
        return jnp.argmax(self.q_values(state.params, obs), axis=-1).astype(jnp.int32)

    def act(self, state: DQNState, key: jax.Array, obs: jax.Array, env_steps: jax.Array, hp: DQNHParams) -> jax.Array:
        """Epsilon-greedy actions for a batch: obs (N, obs_dim) -> (N,) int32."""
        epsilon = explore.linear_epsilon(env_steps, hp.eps_start, hp.eps_end, hp.eps_decay_steps)
        return explore.epsilon_greedy(key, self.q_values(state.params, obs), epsilon)

    def loss_fn(self, params: nets.Params, target_params: nets.Params, batch: Transition, hp: DQNHParams):
        """TD loss of a batch (leaves (B, ...)); returns (loss, mean |td|)."""
        q_tm1 = self.q_values(params, batch.obs_tm1)
        q_tm1_a = jnp.take_along_axis(q_tm1, batch.action[:, None], axis=-1)[:, 0]
        q_t_target = self.q_values(target_params, batch.obs_t)
        if self.double:
            q_t_online = self.q_values(params, batch.obs_t)
            target = double_q_learning_target(q_t_target, q_t_online, batch.reward_t, batch.discount_t, hp.gamma)
        else:
            target = q_learning_target(q_t_target, batch.reward_t, batch.discount_t, hp.gamma)
        td = jax.lax.stop_gradient(target) - q_tm1_a
        return td_loss(td, self.loss, self.huber_delta), jnp.mean(jnp.abs(td))

    def update(self, state: DQNState, key: jax.Array, batch: Transition, hp: DQNHParams) -> tuple[DQNState, dict]:
        """One gradient update and the target update. `key` is unused (kept for the agent protocol)."""
        del key
        grad_fn = jax.value_and_grad(self.loss_fn, has_aux=True)
        (loss, mean_abs_td), grads = grad_fn(state.params, state.target_params, batch, hp)
        clip = self.max_grad_norm if self.max_grad_norm > 0 else None
        params, opt_state = optim.adam_update(grads, state.opt_state, state.params, hp.lr, max_grad_norm=clip)
        updates = state.updates + 1
        if self.target_update == "soft":
            target_params = optim.soft_update(state.target_params, params, hp.tau)
        else:
            target_params = optim.periodic_update(state.target_params, params, updates, self.target_period)
        new_state = DQNState(params=params, target_params=target_params, opt_state=opt_state, updates=updates)
        return new_state, {"loss": loss, "abs_td": mean_abs_td}


def make_dqn(cfg: Config, spec: EnvSpec) -> DQN:
    """Bind the agent section of a config to an env's spec; refuses continuous action spaces."""
    if not isinstance(spec.action, Discrete):
        raise ConfigError(
            f"agent.algo = {cfg.agent.algo!r}: needs a discrete action space; "
            f"env {cfg.env.name!r} has continuous actions"
        )
    if len(spec.obs_shape) != 1:
        raise ConfigError(f"env {cfg.env.name!r}: the MLP agent needs flat observations, got shape {spec.obs_shape}")
    a = cfg.agent
    return DQN(
        obs_dim=spec.obs_shape[0],
        num_actions=spec.action.n,
        hidden=tuple(a.hidden),
        layer_norm=a.layer_norm,
        double=a.double,
        loss=a.loss,
        huber_delta=a.huber_delta,
        max_grad_norm=a.max_grad_norm,
        target_update=a.target_update,
        target_period=a.target_period,
    )


def dqn_hparams(cfg: Config) -> DQNHParams:
    """The swept hyper-parameters of a config as () float32 arrays."""
    f32 = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731
    return DQNHParams(
        lr=f32(cfg.agent.lr),
        gamma=f32(cfg.agent.gamma),
        tau=f32(cfg.agent.tau),
        eps_start=f32(cfg.explore.eps_start),
        eps_end=f32(cfg.explore.eps_end),
        eps_decay_steps=f32(cfg.explore.eps_decay_steps),
    )
