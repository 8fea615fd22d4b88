"""Typed extension points: what the loop asks of an agent, and the optional env protocols that
features of the config need.

An agent is any object with the methods of `Agent` (`agents.dqn.DQN`, `agents.ddpg.DDPG`); a
continuous-action agent that takes the loop's action noise is a `NoisyAgent`. An env is
`envs_mjx.core.Env`; the optional protocols below are methods it may add, found on the env or on
an env it wraps (through wrappers' `.env`):

    GoalEnv      achieved_goal, relabel   replay.hindsight_horizon > 0 (hindsight.py)
    TeacherEnv   demonstration_policy     imitation.steps > 0, imitation.margin_weight > 0 (imitation.py)
    MaskedEnv    action_mask              dqn.action_mask (the DQN agent masks its own choices)

`make_train` checks the env and the agent against what the config asks for (`hooks.make_hooks`)
and refuses a missing method with a one-line `ConfigError` naming it (`missing`).

Shapes: B a batch of transitions, N envs, A discrete actions, d action dimensions, G goal
dimensions; obs_dim the flat observation width.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any, Protocol

import jax

from jaxrl_robots.config import ConfigError


class Agent(Protocol):
    """What the loop, the evaluation and export call on an agent. `state` is the agent's pytree
    (params, target params, optimiser state); `hparams` its swept hyper-parameters pytree."""

    obs_dim: int  # the flat observation width the networks read
    policy_field: str  # the field of the state that the greedy policy needs (policy.npz, export)

    def init(self, key: jax.Array) -> Any:
        """A fresh agent state."""
        ...

    def act(self, state: Any, key: jax.Array, obs: jax.Array, env_steps: jax.Array, hparams: Any) -> jax.Array:
        """Exploring actions for obs (N, obs_dim) at () int32 env_steps: (N,) int32 or (N, d) float32."""
        ...

    def greedy(self, state: Any, obs: jax.Array) -> jax.Array:
        """Greedy actions: obs (N, obs_dim) -> (N,) int32 or (N, d) float32."""
        ...

    def update(self, state: Any, key: jax.Array, batch: Any, hparams: Any, weights: jax.Array, **extras: jax.Array
               ) -> tuple[Any, dict]:
        """One gradient update on a batch (`replay.Transition`, leaves (B, ...)) with (B,) importance
        weights; `extras` are the hooks' per-batch inputs (`demo_action` (B,) int32). Info holds
        "loss" () float32 and "errors" (B,) float32, the priorities of prioritised replay."""
        ...


class NoisyAgent(Agent, Protocol):
    """A continuous-action agent that takes its exploration noise from the loop (OU, sinusoid)."""

    def act(self, state: Any, key: jax.Array, obs: jax.Array, env_steps: jax.Array, hparams: Any,
            noise: jax.Array | None = None) -> jax.Array:
        """mu(obs) + noise * half-range, clipped to the bounds: (N, d); noise (N, d) in action
        half-ranges, or None for the agent's own Gaussian noise."""
        ...


class RestrictableAgent(Agent, Protocol):
    """An agent whose networks can read only the leading observation features (agent.obs_features)."""

    def restrict_obs(self, state: Any, visible: jax.Array) -> Any:
        """The state with first-layer weights on features from () float32 `visible` on at 0."""
        ...


class QAgent(Agent, Protocol):
    """An agent with Q-values over discrete actions (imitation pre-training fits them as logits)."""

    max_grad_norm: float

    def q_values(self, params: Any, obs: jax.Array) -> jax.Array:
        """(..., obs_dim) -> (..., A) float32."""
        ...


class GoalEnv(Protocol):
    """A goal-reaching env whose observation holds the goal: hindsight relabelling."""

    def achieved_goal(self, obs: jax.Array) -> jax.Array:
        """(..., obs_dim) -> (..., G): the goal that an observation has reached."""
        ...

    def relabel(self, batch: Any, goal: jax.Array) -> Any:
        """A `replay.Transition` (leaves (N, ...)) as if its goal had been `goal` (N, G): its
        observations, reward_t and discount_t."""
        ...


class TeacherEnv(Protocol):
    """An env with a hand-coded teacher: imitation pre-training and the large-margin loss."""

    def demonstration_policy(self) -> Callable[[jax.Array], jax.Array]:
        """A batched teacher, obs (N, obs_dim) -> (N,) int32 actions of the env's discrete space."""
        ...


class MaskedEnv(Protocol):
    """An env that forbids some discrete actions in some states: dqn.action_mask."""

    def action_mask(self, obs: jax.Array) -> jax.Array:
        """(..., obs_dim) -> (..., A) bool, the allowed actions (at least one per row)."""
        ...


# How a config error names what an env or agent lacks.
MISSING = {
    GoalEnv: "goal to relabel (achieved_goal and relabel)",
    TeacherEnv: "teacher (demonstration_policy)",
    MaskedEnv: "action_mask(obs)",
    NoisyAgent: "act(..., noise) taking the loop's action noise",
    RestrictableAgent: "restrict_obs(state, visible)",
    QAgent: "q_values(params, obs)",
}


def methods(protocol: type) -> tuple[str, ...]:
    """The method names a protocol declares beyond those of the protocols it extends."""
    return tuple(name for name, value in vars(protocol).items() if callable(value) and not name.startswith("_"))


def optional_parameters(function: Callable) -> set[str]:
    """The names of a function's parameters that have a default (the protocol's keywords)."""
    return {p.name for p in inspect.signature(function).parameters.values() if p.default is not p.empty}


def offers(obj: Any, protocol: type) -> bool:
    """Whether `obj` has every method that `protocol` declares (not None), each taking the
    protocol method's optional keywords (`NoisyAgent.act`'s `noise`)."""
    for name in methods(protocol):
        method = getattr(obj, name, None)
        if method is None:
            return False
        wanted = optional_parameters(getattr(protocol, name))
        if wanted and not wanted <= set(inspect.signature(method).parameters):
            return False
    return True


def find_env(env: Any, protocol: type) -> Any:
    """The first of `env` and the envs it wraps (through `.env`) that offers `protocol`; None if none."""
    while env is not None:
        if offers(env, protocol):
            return env
        env = getattr(env, "env", None)
    return None


def missing(setting: str, value: str, off: str, owner: str, protocol: type) -> ConfigError:
    """The one-line error for a config `setting` = `value` whose env or agent (`owner`, e.g.
    "env 'cartpole'") lacks `protocol`: it names what is missing and the value that turns it off."""
    return ConfigError(f"{setting} = {value}: {owner} has no {MISSING[protocol]}; set {setting} = {off}")
