"""Agents by name: `make_agent(cfg, spec) -> (agent, hparams)`."""

from __future__ import annotations

from typing import Any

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


def make_agent(cfg: Config, spec: EnvSpec) -> tuple[Any, Any]:
    """The agent of `cfg.agent.algo` bound to `spec`, and its swept hyper-parameters from `cfg`."""
    if cfg.agent.algo == "dqn":
        from jaxrl_robots.agents.dqn import dqn_hparams, make_dqn

        return make_dqn(cfg, spec), dqn_hparams(cfg)
    if cfg.agent.algo in ("ddpg", "td3", "d4pg"):
        from jaxrl_robots.agents.ddpg import ddpg_hparams, make_ddpg

        return make_ddpg(cfg, spec), ddpg_hparams(cfg)
    raise ValueError(f"agent.algo = {cfg.agent.algo!r}: unknown")
