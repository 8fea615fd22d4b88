"""Robot environments as pure JAX functions; `make(name, **overrides)` builds one by name, and
`register(name, env_cls, config_cls)` adds an env defined outside this package (docs/extending.md)."""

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


# name -> (env class, config class) of envs added by `register`, whose modules are already imported.
_REGISTERED: dict[str, tuple[type, type]] = {}

# "brax:NAME" is brax's registered env NAME as one of ours (envs_mjx.brax_compat, imported only then).
BRAX_PREFIX = "brax:"


class UnknownEnvError(ValueError):
    """The registry has no env of that name, or the env has no setting of that name."""


def names() -> tuple[str, ...]:
    return tuple(sorted({*_REGISTRY, *_REGISTERED}))


def register(name: str, env_cls: type, config_cls: type) -> None:
    """Make `make(name, **overrides)` build `env_cls(config_cls(**overrides))`: an env of a fork's
    own module or of a test, checked as the built-in ones (setting names, numbers, `RANGES`).

    `config_cls` is a frozen dataclass whose every field has a default. Raises ValueError on a
    name already taken (built-in, registered, or brax's prefix) or a config that is not a dataclass.
    """
    if name in _REGISTRY or name in _REGISTERED or name.startswith(BRAX_PREFIX):
        raise ValueError(f"env {name!r}: the name is taken (a built-in or registered env, or {BRAX_PREFIX}NAME); "
                         "pick another")
    if not (isinstance(config_cls, type) and dataclasses.is_dataclass(config_cls)):
        raise ValueError(f"env {name!r}: config_cls must be a dataclass of the env's settings, got {config_cls!r}")
    _REGISTERED[name] = (env_cls, config_cls)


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
    if name in _REGISTERED:
        env_type, config_type = _REGISTERED[name]
    elif name in _REGISTRY:
        module_name, env_cls, config_cls = _REGISTRY[name]
        module = _import(module_name)
        env_type, config_type = getattr(module, env_cls), getattr(module, config_cls)
    else:
        raise UnknownEnvError(f"env.name = {name!r}: unknown env; known envs are {', '.join(names())}, "
                              f"and brax's as {BRAX_PREFIX}NAME")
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
    return env_type(config_type(**overrides))
