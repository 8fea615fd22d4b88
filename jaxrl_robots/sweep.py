"""Sweeps: seeds x array-valued hyper-parameters as `vmap(train)` in one compiled program.

Only fields that the agent reads as traced arrays (its hparams) may be swept; fields that set a
shape or pick a code path need a separate run. Member i uses `jax.random.key(seed_i)`, so it
equals a single `train` run with that seed and those hyper-parameters.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp

from jaxrl_robots import config
from jaxrl_robots.config import Config, ConfigError

# Config field -> hparams attribute, per agent; anything else is static.
TRACED_FIELDS = {
    "dqn": {
        "agent.lr": "lr",
        "agent.gamma": "gamma",
        "agent.tau": "tau",
        "explore.eps_start": "eps_start",
        "explore.eps_end": "eps_end",
        "explore.eps_decay_steps": "eps_decay_steps",
    },
}


@dataclasses.dataclass(frozen=True)
class Member:
    """One sweep member: its seed and the swept values (config field -> value)."""

    seed: int
    values: tuple[tuple[str, float], ...]


def parse_grid(text: str) -> tuple[str, list[float]]:
    """'section.field=v1,v2,...' -> (field, [v1, v2, ...])."""
    if "=" not in text:
        raise ConfigError(f"--grid {text!r}: expected section.field=v1,v2,...")
    name, raw = text.split("=", 1)
    try:
        values = [float(v) for v in raw.split(",") if v.strip()]
    except ValueError:
        raise ConfigError(f"--grid {text!r}: values must be numbers") from None
    if not values:
        raise ConfigError(f"--grid {text!r}: no values")
    return name.strip(), values


def members(cfg: Config, seeds: Sequence[int], grid: dict[str, Sequence[float]]) -> list[Member]:
    """The cartesian product of seeds and grid values; refuses fields that are not traced."""
    traced = TRACED_FIELDS.get(cfg.agent.algo, {})
    for name, values in grid.items():
        if name not in traced:
            raise ConfigError(
                f"--grid {name}: not sweepable in one program (it sets a shape or a code path, or is unknown); "
                f"sweepable fields are {', '.join(traced)}; run a separate sweep for each value instead"
            )
        section, field = name.split(".")
        is_int = isinstance(getattr(getattr(cfg, section), field), int)
        for v in values:  # each value must pass the config's own validation
            config.replace(cfg, **{section: {field: int(v) if is_int and float(v).is_integer() else v}})
    names = list(grid)
    out = []
    for combo in itertools.product(*(grid[n] for n in names)):
        for seed in seeds:
            out.append(Member(seed=int(seed), values=tuple(zip(names, combo, strict=True))))
    return out


def stack_inputs(cfg: Config, hparams: Any, sweep: Sequence[Member]) -> tuple[jax.Array, Any]:
    """Keys (K,) and hparams with leaves (K,) for the members."""
    traced = TRACED_FIELDS[cfg.agent.algo]
    keys = jnp.stack([jax.random.key(m.seed) for m in sweep])

    def member_hparams(m: Member):
        changes = {traced[name]: jnp.asarray(v, jnp.float32) for name, v in m.values}
        return dataclasses.replace(hparams, **changes)

    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *[member_hparams(m) for m in sweep])
    return keys, stacked
