"""Agents by name: `make_agent(cfg, spec) -> (agent, hparams)`."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from envs_mjx.core import EnvSpec
from jaxrl_robots.config import Config, ConfigError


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
        from jaxrl_robots.agents.dqn import dqn_hparams, make_dqn

        return make_dqn(cfg, spec), dqn_hparams(cfg)
    if cfg.agent.algo in ("ddpg", "td3", "d4pg"):
        from jaxrl_robots.agents.ddpg import ddpg_hparams, make_ddpg

        return make_ddpg(cfg, spec), ddpg_hparams(cfg)
    raise ValueError(f"agent.algo = {cfg.agent.algo!r}: unknown")
