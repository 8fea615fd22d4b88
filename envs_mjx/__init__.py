"""Robot environments as pure JAX functions; `make(name, **overrides)` builds one by name."""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import sys

from envs_mjx.core import check_settings

# name -> (module, env class, config class); modules are imported on first use.
_REGISTRY = {
    "panda_reach": ("envs_mjx.panda", "PandaReach", "PandaReachConfig"),
    "acrobot": ("envs_mjx.classic", "Acrobot", "AcrobotConfig"),
    "balancer": ("envs_mjx.balancer", "Balancer", "BalancerConfig"),
    "balancer_discrete": ("envs_mjx.balancer", "BalancerDiscrete", "BalancerConfig"),
    "cartpole": ("envs_mjx.classic", "CartPole", "CartPoleConfig"),
    "explorer": ("envs_mjx.explorer", "Explorer", "ExplorerConfig"),
    "pendulum": ("envs_mjx.classic", "Pendulum", "PendulumConfig"),
    "spherical": ("envs_mjx.spherical", "Spherical", "SphericalConfig"),
}


# "brax:NAME" is brax's registered env NAME as one of ours (envs_mjx.brax_compat, imported only then).
BRAX_PREFIX = "brax:"


class UnknownEnvError(ValueError):
    """The registry has no env of that name, or the env has no setting of that name."""


def names() -> tuple[str, ...]:
    return tuple(sorted(_REGISTRY))


def _import(module_name: str):
    """Import an env module with stdout sent to stderr: mujoco-mjx prints "Failed to import warp"
    to stdout at import, and stdout carries the command line's JSON."""
    with contextlib.redirect_stdout(sys.stderr):
        return importlib.import_module(module_name)


def make(name: str, **overrides):
    """The env registered as `name`, with settings of its config dataclass replaced by `overrides`;
    "brax:NAME" is brax's env NAME (`envs_mjx.brax_compat.make`: brax's settings, and `max_steps`)."""
    if name.startswith(BRAX_PREFIX):
        return _import("envs_mjx.brax_compat").make(name[len(BRAX_PREFIX):], **overrides)
    if name not in _REGISTRY:
        raise UnknownEnvError(f"env.name = {name!r}: unknown env; known envs are {', '.join(names())}, "
                              f"and brax's as {BRAX_PREFIX}NAME")
    module_name, env_cls, config_cls = _REGISTRY[name]
    module = _import(module_name)
    config_type = getattr(module, config_cls)
    fields = {f.name: f for f in dataclasses.fields(config_type)}
    for key, value in overrides.items():
        if key not in fields:
            raise UnknownEnvError(f"env.params.{key}: unknown setting of {name!r}; it has {', '.join(fields)}")
        default = getattr(config_type(), key)
        if isinstance(default, (int, float)) and not isinstance(default, bool):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise UnknownEnvError(f"env.params.{key} = {value!r}: must be a number")
            if isinstance(default, int) and not isinstance(value, int):
                raise UnknownEnvError(f"env.params.{key} = {value!r}: must be an integer")
    check_settings(config_type, overrides)
    config = config_type(**overrides)
    return getattr(module, env_cls)(config)
