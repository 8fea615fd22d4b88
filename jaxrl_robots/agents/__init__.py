"""Agents by name: `make_agent(cfg, spec) -> (agent, hparams)`."""

from __future__ import annotations

from typing import Any

from envs_mjx.core import EnvSpec
from jaxrl_robots.config import Config


def make_agent(cfg: Config, spec: EnvSpec) -> tuple[Any, Any]:
    """The agent of `cfg.agent.algo` bound to `spec`, and its swept hyper-parameters from `cfg`."""
    if cfg.agent.algo == "dqn":
        from jaxrl_robots.agents.dqn import dqn_hparams, make_dqn

        return make_dqn(cfg, spec), dqn_hparams(cfg)
    if cfg.agent.algo in ("ddpg", "td3", "d4pg"):
        from jaxrl_robots.agents.ddpg import ddpg_hparams, make_ddpg

        return make_ddpg(cfg, spec), ddpg_hparams(cfg)
    raise ValueError(f"agent.algo = {cfg.agent.algo!r}: unknown")
