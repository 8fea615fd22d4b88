"""DDPG, TD3 and D4PG on one agent, for continuous actions (Box); the differences are flags.

Actor mu(s): an MLP obs -> (action_dim,), squashed by tanh onto [low, high]. Critic Q(s, a): an
MLP on the concatenation of obs and the action rescaled to [-1, 1], -> (); with
`critic_action_layer` = 1 the action joins after the first hidden layer instead (Lillicrap et
al.'s critic, the thesis's 2.3.3). The two networks' widths may differ (`actor_hidden`,
`critic_hidden`; empty = `hidden`). With `actor_branch_layer` = k >= 1 the actor is the
spherical-robot paper's (seeds/002 section 5, Fig. 6): k hidden layers shared, then per action
dimension its own remaining hidden layers and a scalar output (`nets.init_branched`), layer norm
after each hidden layer when `actor_layer_norm` (or `layer_norm`, which also covers the critic).
The paper's tanh fork output and sigmoid wheel output need no activation option: tanh onto
[low, high] is centre + half tanh(x), and with low = 0 that is high (1 + tanh(x)) / 2 =
high sigmoid(2 x), the paper's non-negative wheel torque. One update:

    a'   = mu_target(s')                      TD3: + clip(N(0, target_noise), -c, c), onto the bounds
    y    = r + gamma d min_i Q_target_i(s', a')   (DDPG: one critic, so no min)
    critic loss  sum_i mean_b w_b 0.5 (Q_i(s, a) - y)^2
    actor loss   -mean_b Q_1(s, mu(s)) + l2 mean_b x(s)^2   every `policy_delay` updates (DDPG: every
                 update); x the pre-tanh output, l2 = `ddpg.actor_preact_l2` (default 0)
    targets      Polyak with tau, after each critic update (the actor target with the actor)

(Lillicrap et al. 2016; Fujimoto et al. 2018: twin critics, delayed actor, target smoothing.)
D4PG (Barth-Maron et al. 2018) makes the critic categorical: logits over `num_atoms` returns on
linspace(v_min, v_max), the target distribution of r + gamma d Z_target(s', mu_target(s'))
projected onto that support as in C51, a cross-entropy loss, and the actor ascending the mean
of Z(s, mu(s)); with `replay.n_step` and prioritised replay (priorities from the cross-entropy)
it is the paper's agent.
Noise scales are fractions of the action half-range, so one setting fits any bounds. The update
returns |y - Q_1(s, a)| per transition, for prioritised replay.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from envs_mjx.core import Box, EnvSpec, pytree_dataclass
from jaxrl_robots import nets, optim
from jaxrl_robots.agents import HParams, check_obs_features, flat_obs_dim
from jaxrl_robots.agents.dqn import categorical_projection
from jaxrl_robots.config import AgentConfig, Config, DDPGConfig
from jaxrl_robots.replay import Transition


@pytree_dataclass
class DDPGState:
    actor: nets.Params
    critics: tuple  # one (DDPG) or two (TD3) critic params
    target_actor: nets.Params
    target_critics: tuple
    actor_opt: optim.AdamState
    critic_opt: optim.AdamState
    updates: jax.Array  # () int32, critic updates so far


@dataclasses.dataclass(frozen=True)
class DDPG:
    """Static settings of the agent (shapes and code paths); see `make_ddpg`."""

    policy_field = "actor"  # the field of DDPGState that the greedy policy needs (policy.npz)

    obs_dim: int
    low: tuple[float, ...]
    high: tuple[float, ...]
    agent: AgentConfig  # the options every agent reads (algo, hidden widths, target updates, D4PG's support)
    options: DDPGConfig = DDPGConfig()  # the DDPG family's own options (actor, critic, TD3's)

    @property
    def twin(self) -> bool:
        """TD3: two critics, the target takes their minimum."""
        return self.agent.algo == "td3"

    @property
    def smooth_target(self) -> bool:
        """TD3: noise on the target action."""
        return self.agent.algo == "td3"

    @property
    def distributional(self) -> bool:
        """D4PG: a categorical critic."""
        return self.agent.algo == "d4pg"

    @property
    def policy_delay(self) -> int:
        """Critic updates per actor update: `ddpg.policy_delay` for TD3, else 1."""
        return self.options.policy_delay if self.agent.algo == "td3" else 1

    @property
    def actor_widths(self) -> tuple[int, ...]:
        return self.options.actor_widths(self.agent)

    @property
    def critic_widths(self) -> tuple[int, ...]:
        return self.options.critic_widths(self.agent)

    @property
    def actor_norm(self) -> bool:
        """Whether the actor's hidden layers have layer norm."""
        return self.agent.layer_norm or self.options.actor_layer_norm

    @property
    def support(self) -> jax.Array:
        """(num_atoms,) float32 returns of the categorical critic's atoms."""
        return jnp.linspace(self.agent.v_min, self.agent.v_max, self.agent.num_atoms, dtype=jnp.float32)

    @property
    def action_dim(self) -> int:
        return len(self.low)

    def _bounds(self) -> tuple[jax.Array, jax.Array]:
        low, high = jnp.asarray(self.low, jnp.float32), jnp.asarray(self.high, jnp.float32)
        return (high + low) / 2, (high - low) / 2  # centre, half-range

    def init(self, key: jax.Array) -> DDPGState:
        key_actor, *key_critics = jax.random.split(key, 3)
        actor = self.init_actor(key_actor)
        critics = tuple(self.init_critic(k) for k in key_critics[: 2 if self.twin else 1])
        return DDPGState(
            actor=actor,
            critics=critics,
            target_actor=actor,
            target_critics=critics,
            actor_opt=optim.init_adam(actor),
            critic_opt=optim.init_adam(critics),
            updates=jnp.zeros((), jnp.int32),
        )

    def restrict_obs(self, state: DDPGState, visible: jax.Array) -> DDPGState:
        """A fresh `init` state whose networks read only the first `visible` observation features
        (`nets.restrict_inputs` on each network's first layer; the targets copies, as at init)."""
        def first(layers: list) -> list:
            return [nets.restrict_inputs(layers[0], visible, self.obs_dim), *layers[1:]]

        if self.options.actor_branch_layer == 0:
            actor = first(state.actor)
        else:
            actor = {**state.actor, "trunk": first(state.actor["trunk"])}
        if self.options.critic_action_layer == 0:
            critics = tuple(first(c) for c in state.critics)
        else:
            critics = tuple({**c, "obs": nets.restrict_inputs(c["obs"], visible, self.obs_dim)} for c in state.critics)
        return dataclasses.replace(state, actor=actor, critics=critics, target_actor=actor, target_critics=critics)

    def init_actor(self, key: jax.Array) -> nets.Params:
        """An MLP obs -> action_dim (`actor_branch_layer` 0), or a branched one with a scalar head per action dim."""
        sizes = (self.obs_dim, *self.actor_widths, self.action_dim)
        if self.options.actor_branch_layer == 0:
            return nets.init_mlp(key, sizes, self.actor_norm)
        return nets.init_branched(key, sizes, self.options.actor_branch_layer, self.actor_norm)

    def init_critic(self, key: jax.Array) -> nets.Params:
        """An MLP on (obs, action) (`critic_action_layer` 0), or {"obs": the first hidden layer on
        obs alone, "joint": an MLP on (its output, action)} (1)."""
        out = self.agent.num_atoms if self.distributional else 1
        widths, norm = self.critic_widths, self.agent.layer_norm
        if self.options.critic_action_layer == 0:
            return nets.init_mlp(key, (self.obs_dim + self.action_dim, *widths, out), norm)
        key_obs, key_joint = jax.random.split(key)
        first = nets.init_mlp(key_obs, (self.obs_dim, widths[0], 1), norm)[0]
        joint = nets.init_mlp(key_joint, (widths[0] + self.action_dim, *widths[1:], out), norm)
        return {"obs": first, "joint": joint}

    # ---- networks --------------------------------------------------------------------------
    def actor_out(self, actor: nets.Params, obs: jax.Array) -> jax.Array:
        """The actor's pre-squash outputs: (..., obs_dim) -> (..., action_dim)."""
        if self.options.actor_branch_layer == 0:
            return nets.apply_mlp(actor, obs)
        return nets.apply_branched(actor, obs)

    def squash(self, pre: jax.Array) -> jax.Array:
        """Pre-squash outputs onto [low, high] by tanh: (..., action_dim) -> (..., action_dim)."""
        centre, half = self._bounds()
        return centre + half * jnp.tanh(pre)

    def policy(self, actor: nets.Params, obs: jax.Array) -> jax.Array:
        """mu(s): (..., obs_dim) -> (..., action_dim) in [low, high]."""
        return self.squash(self.actor_out(actor, obs))

    def critic_out(self, critic: nets.Params, obs: jax.Array, action: jax.Array) -> jax.Array:
        """The critic on (obs, action in [-1, 1]): (..., 1), or (..., num_atoms) logits (D4PG)."""
        centre, half = self._bounds()
        scaled = (action - centre) / half
        if self.options.critic_action_layer == 0:
            return nets.apply_mlp(critic, jnp.concatenate([obs, scaled], axis=-1))
        hidden = nets.apply_hidden(critic["obs"], obs)
        return nets.apply_mlp(critic["joint"], jnp.concatenate([hidden, scaled], axis=-1))

    def q(self, critic: nets.Params, obs: jax.Array, action: jax.Array) -> jax.Array:
        """Q(s, a): (..., obs_dim), (..., action_dim) -> (...); D4PG: the mean of Z(s, a)."""
        out = self.critic_out(critic, obs, action)
        if self.distributional:
            return jnp.sum(jax.nn.softmax(out, axis=-1) * self.support, axis=-1)
        return out[..., 0]

    def greedy(self, state: DDPGState, obs: jax.Array) -> jax.Array:
        """Noise-free actions: (N, obs_dim) -> (N, action_dim) float32."""
        return self.policy(state.actor, obs)

    def act(self, state: DDPGState, key: jax.Array, obs: jax.Array, env_steps: jax.Array, hp: HParams,
            noise: jax.Array | None = None) -> jax.Array:
        """mu(s) plus noise, clipped to the bounds: (N, action_dim).

        noise: (N, action_dim) in action half-ranges (from the loop: Ornstein-Uhlenbeck or
        sinusoid noise), or None for fresh Gaussian noise of `noise_std` half-ranges.
        """
        del env_steps
        centre, half = self._bounds()
        action = self.policy(state.actor, obs)
        if noise is None:
            noise = hp.noise_std * jax.random.normal(key, action.shape)
        return jnp.clip(action + noise * half, centre - half, centre + half)

    # ---- losses ----------------------------------------------------------------------------
    def target_action(self, target_actor: nets.Params, key: jax.Array, obs_t: jax.Array, hp: HParams):
        """a' = mu_target(s'), with TD3's clipped smoothing noise when `smooth_target`."""
        action = self.policy(target_actor, obs_t)
        if not self.smooth_target:
            return action
        centre, half = self._bounds()
        noise = jnp.clip(hp.target_noise * jax.random.normal(key, action.shape), -hp.target_noise_clip,
                         hp.target_noise_clip)
        return jnp.clip(action + noise * half, centre - half, centre + half)

    def critic_target(self, state: DDPGState, key: jax.Array, batch: Transition, hp: HParams) -> jax.Array:
        """y = r + gamma d min_i Q_target_i(s', a'): (B,)."""
        a_t = self.target_action(state.target_actor, key, batch.obs_t, hp)
        q_t = jnp.min(jnp.stack([self.q(c, batch.obs_t, a_t) for c in state.target_critics]), axis=0)
        return batch.reward_t + hp.gamma * batch.discount_t * q_t

    def categorical_target(self, state: DDPGState, key: jax.Array, batch: Transition, hp: HParams):
        """D4PG: the target distribution (B, num_atoms) of r + gamma d Z_target(s', a') on the support."""
        a_t = self.target_action(state.target_actor, key, batch.obs_t, hp)
        probs_t = jax.nn.softmax(self.critic_out(state.target_critics[0], batch.obs_t, a_t), axis=-1)
        atoms_t = batch.reward_t[:, None] + (hp.gamma * batch.discount_t)[:, None] * self.support[None, :]
        return categorical_projection(atoms_t, probs_t, self.support)

    def categorical_loss(self, critics: tuple, target: jax.Array, batch: Transition, weights: jax.Array):
        """D4PG: weighted mean cross-entropy to the projected target; aux: per-transition cross-entropy."""
        logits = self.critic_out(critics[0], batch.obs_tm1, batch.action)
        cross_entropy = -jnp.sum(jax.lax.stop_gradient(target) * jax.nn.log_softmax(logits), axis=-1)
        return jnp.mean(weights * cross_entropy), jax.lax.stop_gradient(cross_entropy)

    def critic_loss(self, critics: tuple, target: jax.Array, batch: Transition, weights: jax.Array):
        """Sum over critics of the weighted mean 0.5 (Q_i(s, a) - y)^2; aux: |y - Q_1(s, a)| (B,)."""
        if self.distributional:
            return self.categorical_loss(critics, target, batch, weights)
        losses, errors = [], None
        for critic in critics:
            td = jax.lax.stop_gradient(target) - self.q(critic, batch.obs_tm1, batch.action)
            losses.append(jnp.mean(weights * 0.5 * jnp.square(td)))
            errors = jnp.abs(td) if errors is None else errors
        return sum(losses), jax.lax.stop_gradient(errors)

    def actor_loss(self, actor: nets.Params, critic: nets.Params, obs: jax.Array, preact_l2: jax.Array) -> jax.Array:
        """-mean Q_1(s, mu(s)) + preact_l2 mean(x^2), x the actor's pre-tanh outputs: the deterministic
        policy gradient through the first critic, and a pull back from tanh's flat tails."""
        pre = self.actor_out(actor, obs)
        return -jnp.mean(self.q(critic, obs, self.squash(pre))) + preact_l2 * jnp.mean(jnp.square(pre))

    # ---- the update --------------------------------------------------------------------------
    def update(
        self, state: DDPGState, key: jax.Array, batch: Transition, hp: HParams, weights: jax.Array | None = None
    ) -> tuple[DDPGState, dict]:
        """One critic update, the actor update when due, the target updates. Info: "loss" (the
        critic's), "actor_loss", "errors" (B,): |TD error| of the first critic, or D4PG's
        cross-entropy."""
        if weights is None:
            weights = jnp.ones(batch.reward_t.shape, jnp.float32)
        clip = self.agent.max_grad_norm if self.agent.max_grad_norm > 0 else None
        target_fn = self.categorical_target if self.distributional else self.critic_target
        target = target_fn(state, key, batch, hp)
        (critic_loss, errors), grads = jax.value_and_grad(self.critic_loss, has_aux=True)(
            state.critics, target, batch, weights)
        critics, critic_opt = optim.adam_update(grads, state.critic_opt, state.critics, hp.lr,
                                                max_grad_norm=clip)
        updates = state.updates + 1

        actor_loss, actor_grads = jax.value_and_grad(self.actor_loss)(state.actor, critics[0], batch.obs_tm1,
                                                                     hp.actor_preact_l2)
        new_actor, new_actor_opt = optim.adam_update(actor_grads, state.actor_opt, state.actor, hp.actor_lr,
                                                     max_grad_norm=clip)
        due = (updates % self.policy_delay) == 0
        pick = lambda new, old: jax.tree.map(lambda n, o: jnp.where(due, n, o), new, old)  # noqa: E731
        actor, actor_opt = pick(new_actor, state.actor), pick(new_actor_opt, state.actor_opt)
        target_actor = pick(optim.soft_update(state.target_actor, actor, hp.tau), state.target_actor)
        target_critics = optim.soft_update(state.target_critics, critics, hp.tau)
        new_state = DDPGState(actor=actor, critics=critics, target_actor=target_actor, target_critics=target_critics,
                              actor_opt=actor_opt, critic_opt=critic_opt, updates=updates)
        return new_state, {"loss": critic_loss, "actor_loss": actor_loss, "abs_td": jnp.mean(errors),
                           "errors": errors}


def make_ddpg(cfg: Config, spec: EnvSpec) -> DDPG:
    """Bind the agent's config sections ("ddpg", "td3" or "d4pg") to an env's spec; refuses discrete actions."""
    obs_dim = flat_obs_dim(cfg, spec, Box, "discrete", "'dqn'")
    check_obs_features(cfg, obs_dim)
    return DDPG(obs_dim=obs_dim, low=tuple(float(x) for x in spec.action.low),
                high=tuple(float(x) for x in spec.action.high), agent=cfg.agent, options=cfg.ddpg)
