"""Agents by name: `make_agent(cfg, spec) -> (agent, hparams)`; `HParams`, the traced
hyper-parameters an agent reads (the config fields declared `traced`, `config.traced_fields`)."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from envs_mjx.core import EnvSpec
from jaxrl_robots.config import Config, ConfigError, traced_fields


@jax.tree_util.register_pytree_with_keys_class
class HParams:
    """Hyper-parameters a sweep may vary, by name (`hp.lr`, `hp.gamma`, `hp.eps_start`, ...): each a
    () float32 array (a batch of them under vmap). A pytree whose leaves are the values, in the
    order given."""

    def __init__(self, **values: Any):
        object.__setattr__(self, "_values", dict(values))

    def __getattr__(self, name: str) -> Any:
        values = self.__dict__.get("_values", {})
        if name not in values:
            raise AttributeError(f"no hyper-parameter {name!r}; these are traced: {', '.join(values)}")
        return values[name]

    def __setattr__(self, name: str, value: Any):
        raise AttributeError("HParams is immutable; use replace")

    def __repr__(self) -> str:
        return f"HParams({', '.join(f'{k}={v!r}' for k, v in self._values.items())})"

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._values)

    def replace(self, **changes: Any) -> HParams:
        """A copy with the values of `changes` (names it already has) in place of its own."""
        unknown = set(changes) - set(self._values)
        if unknown:
            raise AttributeError(f"no hyper-parameter {', '.join(sorted(unknown))}; these are traced: "
                                 f"{', '.join(self._values)}")
        return HParams(**{**self._values, **changes})

    def tree_flatten_with_keys(self):
        return [(jax.tree_util.GetAttrKey(k), v) for k, v in self._values.items()], tuple(self._values)

    @classmethod
    def tree_unflatten(cls, names: tuple, leaves: Any) -> HParams:
        return cls(**dict(zip(names, leaves, strict=True)))


def hparams(cfg: Config) -> HParams:
    """The traced fields of `cfg` that its agent (`agent.algo`) reads, as () float32 arrays."""
    values = {}
    for dotted, name in traced_fields(cfg.agent.algo).items():
        section, field = dotted.split(".")
        values[name] = jnp.asarray(getattr(getattr(cfg, section), field), jnp.float32)
    return HParams(**values)


def flat_obs_dim(cfg: Config, spec: EnvSpec, action_type: type, other: str, use: str) -> int:
    """The observation width of `spec` for an MLP agent whose actions are `action_type`; a
    `ConfigError` naming the mismatch (the env's actions are `other`, try `use`) or a non-flat
    observation otherwise."""
    if not isinstance(spec.action, action_type):
        kind = "a discrete" if other == "continuous" else "a continuous (Box)"
        raise ConfigError(f"agent.algo = {cfg.agent.algo!r}: needs {kind} action space; "
                          f"env {cfg.env.name!r} has {other} actions (use agent.algo = {use})")
    if len(spec.obs_shape) != 1:
        raise ConfigError(f"env {cfg.env.name!r}: the MLP agent needs flat observations, got shape {spec.obs_shape}")
    return spec.obs_shape[0]


def check_obs_features(cfg: Config, obs_dim: int) -> None:
    """A `ConfigError` unless `agent.obs_features` is 0 (all) or at most the observation width."""
    if cfg.agent.obs_features > obs_dim:
        raise ConfigError(f"agent.obs_features = {cfg.agent.obs_features}: the env {cfg.env.name!r} has "
                          f"{obs_dim} observation features (0 = all of them)")


def visible_features(obs_features: jax.Array, obs_dim: int) -> jax.Array:
    """() float32: how many leading observation features the learner reads (`agent.obs_features`,
    traced; 0 means all `obs_dim`)."""
    return jnp.where(obs_features > 0, obs_features, jnp.float32(obs_dim))


def mask_obs(obs: jax.Array, visible: jax.Array) -> jax.Array:
    """(..., obs_dim) observations with the features from index `visible` on set to 0."""
    return jnp.where(jnp.arange(obs.shape[-1], dtype=jnp.float32) < visible, obs, 0.0).astype(obs.dtype)


def make_agent(cfg: Config, spec: EnvSpec) -> tuple[Any, Any]:
    """The agent of `cfg.agent.algo` bound to `spec`, and its swept hyper-parameters from `cfg`."""
    if cfg.agent.algo == "dqn":
        from jaxrl_robots.agents.dqn import make_dqn

        return make_dqn(cfg, spec), hparams(cfg)
    if cfg.agent.algo in ("ddpg", "td3", "d4pg"):
        from jaxrl_robots.agents.ddpg import make_ddpg

        return make_ddpg(cfg, spec), hparams(cfg)
    raise ValueError(f"agent.algo = {cfg.agent.algo!r}: unknown")
