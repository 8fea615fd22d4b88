"""The DQN family on one agent: DQN, Double DQN and C51, each with uniform, two-bucket or
prioritised replay and n-step returns (flags of the config, not copies).

Q(s, .) is an MLP obs -> (num_actions,), or with `dueling` a network whose value and advantage
streams meet as V + A - mean(A) (Wang et al. 2016; `nets.init_dueling`). With `distributional`
(C51, Bellemare et al. 2017) the MLP gives (num_actions, num_atoms) logits of a categorical
return distribution on the fixed support z = linspace(v_min, v_max, num_atoms), and
Q(s, a) = sum_k p_k(s, a) z_k. One gradient update minimises the importance-weighted Huber or
squared TD error (C51: the cross-entropy to the projected target distribution) of a batch
against a target network, then updates the target (hard copy every `target_period` updates, or
Polyak averaging with `tau`). It returns the per-transition errors that prioritised replay uses
as new priorities.

With an action mask (`dqn.action_mask`: the env's `action_mask(obs)`, (..., A) bool) every
choice the agent makes is among the allowed actions only: the greedy and exploring actions, the
bootstrap action of the target, the max of advantage learning's gap and of the large-margin loss.
The values of forbidden actions are never fitted (no transition takes them) and never read.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp

from envs_mjx.core import Discrete, EnvSpec, pytree_dataclass
from jaxrl_robots import explore, nets, optim
from jaxrl_robots.agents import HParams, check_obs_features, flat_obs_dim
from jaxrl_robots.config import AgentConfig, Config, DQNConfig, ImitationConfig
from jaxrl_robots.replay import Transition


@pytree_dataclass
class DQNState:
    params: nets.Params
    target_params: nets.Params
    opt_state: optim.AdamState
    updates: jax.Array  # () int32, gradient updates so far


def masked(q: jax.Array, allowed: jax.Array | None) -> jax.Array:
    """q (..., A) with the actions that `allowed` (..., A) bool forbids at -inf (q itself if None),
    so that max and argmax pick among the allowed ones (each row must allow one)."""
    return q if allowed is None else jnp.where(allowed, q, -jnp.inf)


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


def action_gap(q: jax.Array, action: jax.Array) -> jax.Array:
    """max_b Q(s, b) - Q(s, a) >= 0: q (B, A), action (B,) int32 -> (B,). Advantage learning
    (Bellemare et al. 2016, "Increasing the Action Gap") subtracts alpha times this from the
    target, so non-greedy actions' values sink below the greedy one's by a margin the fitting noise
    cannot close, where the plain target leaves neighbouring actions nearly tied."""
    return jnp.max(q, axis=-1) - jnp.take_along_axis(q, action[:, None], axis=-1)[:, 0]


def large_margin_loss(q: jax.Array, demo_action: jax.Array, margin: float) -> jax.Array:
    """DQfD's supervised loss (Hester et al. 2018, eq. 2): max_a [Q(s, a) + l(a_E, a)] - Q(s, a_E),
    with l = `margin` for a != a_E and 0 for a = a_E; 0 once the teacher's action a_E leads every
    other by at least the margin. q: (B, A); demo_action: (B,) int. Returns (B,)."""
    lead = jnp.where(jax.nn.one_hot(demo_action, q.shape[-1], dtype=bool), 0.0, margin)
    return jnp.max(q + lead, axis=-1) - jnp.take_along_axis(q, demo_action[:, None], axis=-1)[:, 0]


def td_loss(td: jax.Array, kind: str, huber_delta: float) -> jax.Array:
    """Per-transition 0.5 td^2 ("mse") or the Huber loss with `huber_delta` ("huber"): (B,) -> (B,)."""
    if kind == "mse":
        return 0.5 * jnp.square(td)
    abs_td = jnp.abs(td)
    quadratic = jnp.minimum(abs_td, huber_delta)
    return 0.5 * jnp.square(quadratic) + huber_delta * (abs_td - quadratic)


def categorical_projection(atoms_t: jax.Array, probs_t: jax.Array, support: jax.Array) -> jax.Array:
    """Project distributions with atoms `atoms_t` (B, K) and masses `probs_t` (B, K) onto the fixed
    `support` (K,) (Bellemare et al. 2017, Algorithm 1): each atom, clipped to the support's range,
    splits its mass between its two neighbouring support points in proportion to closeness.

    Each atom's position on the support, b = (clip(Tz_j) - z_0) / dz, gives its lower neighbour
    l = floor(b) and the upper one l + 1 (the last point itself at the top, where b - l = 0); the
    masses p_j (1 - (b - l)) and p_j (b - l) are scatter-added there. An atom exactly on a support
    point puts all its mass on it. O(B K), against O(B K^2) for the dense form
    sum_j [1 - |clip(Tz_j) - z_i| / dz]_0^1 p_j that it replaced (0.16 ms against 0.84 ms for
    B = 256, K = 51, jitted alone on the 2-core CPU; the two agree to 5e-7).
    """
    k = support.shape[0]
    dz = support[1] - support[0]
    b = (jnp.clip(atoms_t, support[0], support[-1]) - support[0]) / dz  # (B, K) in [0, K - 1]
    lower = jnp.clip(jnp.floor(b), 0, k - 1)
    frac = b - lower
    lower = lower.astype(jnp.int32)
    upper = jnp.minimum(lower + 1, k - 1)
    rows = jnp.broadcast_to(jnp.arange(atoms_t.shape[0])[:, None], atoms_t.shape)
    out = jnp.zeros(probs_t.shape, probs_t.dtype)
    out = out.at[rows, lower].add(probs_t * (1.0 - frac))
    return out.at[rows, upper].add(probs_t * frac)


@dataclasses.dataclass(frozen=True)
class DQN:
    """Static settings of the agent (shapes and code paths); see `make_dqn`."""

    policy_field = "params"  # the field of DQNState that the greedy policy needs (policy.npz)

    obs_dim: int
    num_actions: int
    agent: AgentConfig  # the options every agent reads (hidden widths, loss, target updates, C51's support)
    options: DQNConfig = DQNConfig()  # the DQN family's own options (double, dueling, C51, ...)
    imitation: ImitationConfig = ImitationConfig()  # its large-margin loss (margin_weight 0 = off)
    action_mask: Callable | None = None  # dqn.action_mask: the env's obs (..., obs_dim) -> (..., A) bool

    @property
    def output_dim(self) -> int:
        return self.num_actions * (self.agent.num_atoms if self.options.distributional else 1)

    @property
    def support(self) -> jax.Array:
        """(num_atoms,) float32 return values of the C51 atoms."""
        return jnp.linspace(self.agent.v_min, self.agent.v_max, self.agent.num_atoms, dtype=jnp.float32)

    def init(self, key: jax.Array) -> DQNState:
        sizes = (self.obs_dim, *self.agent.hidden, self.output_dim)
        params = (nets.init_dueling if self.options.dueling else nets.init_mlp)(key, sizes, self.agent.layer_norm)
        return DQNState(
            params=params,
            target_params=params,
            opt_state=optim.init_adam(params),
            updates=jnp.zeros((), jnp.int32),
        )

    def restrict_obs(self, state: DQNState, visible: jax.Array) -> DQNState:
        """A fresh `init` state whose network reads only the first `visible` observation features
        (`nets.restrict_inputs` on its first layer; the target a copy, as at init)."""
        params = [nets.restrict_inputs(state.params[0], visible, self.obs_dim), *state.params[1:]]
        return dataclasses.replace(state, params=params, target_params=params)

    def logits(self, params: nets.Params, obs: jax.Array) -> jax.Array:
        """C51 logits: (..., obs_dim) -> (..., num_actions, num_atoms)."""
        out = nets.apply_mlp(params, obs)
        return out.reshape(out.shape[:-1] + (self.num_actions, self.agent.num_atoms))

    def q_values(self, params: nets.Params, obs: jax.Array) -> jax.Array:
        """(..., obs_dim) -> (..., num_actions); C51: the means of the return distributions."""
        if self.options.distributional:
            return jnp.sum(jax.nn.softmax(self.logits(params, obs), axis=-1) * self.support, axis=-1)
        return (nets.apply_dueling if self.options.dueling else nets.apply_mlp)(params, obs)

    def allowed(self, obs: jax.Array) -> jax.Array | None:
        """(..., obs_dim) -> (..., A) bool, the actions the env's mask allows; None without a mask."""
        return None if self.action_mask is None else self.action_mask(obs)

    def greedy(self, state: DQNState, obs: jax.Array) -> jax.Array:
        """Greedy actions: (N, obs_dim) -> (N,) int32."""
        return jnp.argmax(masked(self.q_values(state.params, obs), self.allowed(obs)), axis=-1).astype(jnp.int32)

    def act(self, state: DQNState, key: jax.Array, obs: jax.Array, env_steps: jax.Array, hp: HParams) -> jax.Array:
        """Epsilon-greedy actions for a batch: obs (N, obs_dim) -> (N,) int32."""
        epsilon = explore.linear_epsilon(env_steps, hp.eps_start, hp.eps_end, hp.eps_decay_steps)
        return explore.epsilon_greedy(key, self.q_values(state.params, obs), epsilon, self.allowed(obs))

    def bootstrap_action(self, params: nets.Params, target_params: nets.Params, obs_t: jax.Array) -> jax.Array:
        """(B,) int32 a' of the target: argmax of the online net (Double) or of the target net."""
        q_t = self.q_values(params if self.options.double else target_params, obs_t)
        return jnp.argmax(masked(q_t, self.allowed(obs_t)), axis=-1)

    def scalar_errors(self, params: nets.Params, target_params: nets.Params, batch: Transition, hp: HParams):
        """Per-transition (loss, |TD error|), each (B,), of the scalar Q head."""
        q_tm1 = self.q_values(params, batch.obs_tm1)
        q_tm1_a = jnp.take_along_axis(q_tm1, batch.action[:, None], axis=-1)[:, 0]
        allowed_t = self.allowed(batch.obs_t)
        q_t_target = masked(self.q_values(target_params, batch.obs_t), allowed_t)
        if self.options.double:
            q_t_online = masked(self.q_values(params, batch.obs_t), allowed_t)
            target = double_q_learning_target(q_t_target, q_t_online, batch.reward_t, batch.discount_t, hp.gamma)
        else:
            target = q_learning_target(q_t_target, batch.reward_t, batch.discount_t, hp.gamma)
        if self.options.advantage_alpha > 0:  # static; when off, the program has no such term
            q_tm1_target = masked(self.q_values(target_params, batch.obs_tm1), self.allowed(batch.obs_tm1))
            target = target - self.options.advantage_alpha * action_gap(q_tm1_target, batch.action)
        td = jax.lax.stop_gradient(target) - q_tm1_a
        return td_loss(td, self.agent.loss, self.agent.huber_delta), jnp.abs(td)

    def categorical_errors(self, params: nets.Params, target_params: nets.Params, batch: Transition, hp: HParams):
        """Per-transition (cross-entropy, cross-entropy), each (B,), of the C51 head: the target is
        the distribution of r + gamma d Z_target(s', a') projected onto the support."""
        a_t = self.bootstrap_action(params, target_params, batch.obs_t)
        logits_t = jnp.take_along_axis(self.logits(target_params, batch.obs_t), a_t[:, None, None], axis=1)[:, 0]
        atoms_t = batch.reward_t[:, None] + (hp.gamma * batch.discount_t)[:, None] * self.support[None, :]
        target = jax.lax.stop_gradient(categorical_projection(atoms_t, jax.nn.softmax(logits_t), self.support))
        logits_tm1 = jnp.take_along_axis(self.logits(params, batch.obs_tm1), batch.action[:, None, None], axis=1)[:, 0]
        cross_entropy = -jnp.sum(target * jax.nn.log_softmax(logits_tm1), axis=-1)
        return cross_entropy, cross_entropy

    def loss_fn(self, params: nets.Params, target_params: nets.Params, batch: Transition, hp: HParams, weights,
                demo_action=None):
        """Weighted mean loss of a batch (leaves (B, ...)), plus `imitation.margin_weight` times the mean
        large-margin loss toward `demo_action` (B,) where given; aux: the per-transition errors (B,)."""
        errors_fn = self.categorical_errors if self.options.distributional else self.scalar_errors
        per_transition, errors = errors_fn(params, target_params, batch, hp)
        loss = jnp.mean(weights * per_transition)
        if demo_action is not None:  # static: only with imitation.margin_weight > 0
            q_tm1 = masked(self.q_values(params, batch.obs_tm1), self.allowed(batch.obs_tm1))
            loss = loss + self.imitation.margin_weight * jnp.mean(large_margin_loss(q_tm1, demo_action,
                                                                                  self.imitation.margin))
        return loss, jax.lax.stop_gradient(errors)

    def update(
        self, state: DQNState, key: jax.Array, batch: Transition, hp: HParams, weights: jax.Array | None = None,
        demo_action: jax.Array | None = None,
    ) -> tuple[DQNState, dict]:
        """One gradient update and the target update; `weights` (B,) are importance weights (all 1
        if None); `demo_action` (B,) int, the teacher's actions at `batch.obs_tm1`, adds the
        large-margin loss (None: the TD loss alone). Info: "loss" (), "abs_td" () mean error,
        "errors" (B,) the new priorities' source (|TD error|, or C51's cross-entropy). `key` is
        unused (kept for the agent protocol)."""
        del key
        if weights is None:
            weights = jnp.ones(batch.reward_t.shape, jnp.float32)
        grad_fn = jax.value_and_grad(self.loss_fn, has_aux=True)
        (loss, errors), grads = grad_fn(state.params, state.target_params, batch, hp, weights, demo_action)
        clip = self.agent.max_grad_norm if self.agent.max_grad_norm > 0 else None
        params, opt_state = optim.adam_update(grads, state.opt_state, state.params, hp.lr, max_grad_norm=clip)
        updates = state.updates + 1
        if self.agent.target_update == "soft":
            target_params = optim.soft_update(state.target_params, params, hp.tau)
        else:
            target_params = optim.periodic_update(state.target_params, params, updates, self.agent.target_period)
        new_state = DQNState(params=params, target_params=target_params, opt_state=opt_state, updates=updates)
        return new_state, {"loss": loss, "abs_td": jnp.mean(errors), "errors": errors}


def make_dqn(cfg: Config, spec: EnvSpec) -> DQN:
    """Bind the agent's config sections to an env's spec; refuses continuous action spaces."""
    obs_dim = flat_obs_dim(cfg, spec, Discrete, "continuous", "'ddpg', 'td3' or 'd4pg'")
    check_obs_features(cfg, obs_dim)
    return DQN(obs_dim=obs_dim, num_actions=spec.action.n, agent=cfg.agent, options=cfg.dqn, imitation=cfg.imitation)
