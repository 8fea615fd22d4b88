"""What several test modules share: the CLI called in-process and its one-line errors, the
environment of a subprocess that sees forced host devices, a tiny cartpole experiment, and agents
built from options by name.
(`conftest.py` holds the shared fixtures; pytest puts this folder on `sys.path`, so tests import
this as `helpers`.)"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import os
from types import SimpleNamespace

from jaxrl_robots import cli


def make_agent_of(cls: type, values: dict, **sections: type):
    """An agent dataclass `cls` from `values` (option name -> value): a field of `cls` itself
    (obs_dim, action_mask, ...) is set as it is; any other option goes into the first of `sections`
    (field name of `cls` -> config class) that declares it."""
    own = {f.name for f in dataclasses.fields(cls)} - set(sections)
    grouped: dict[str, dict] = {name: {} for name in sections}
    out = {}
    for key, value in values.items():
        if key in own:
            out[key] = value
            continue
        owner = next(n for n, section in sections.items() if key in {f.name for f in dataclasses.fields(section)})
        grouped[owner][key] = value
    return cls(**out, **{name: sections[name](**fields) for name, fields in grouped.items()})


def call(*argv: str) -> SimpleNamespace:
    """`cli.main(argv)` in-process; returns the exit code and what it printed."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = cli.main(list(argv))
    return SimpleNamespace(rc=rc, stdout=out.getvalue(), stderr=err.getvalue())


def assert_one_line_error(result: SimpleNamespace, *words: str):
    """Exit code 2, nothing on stdout, one `jaxrl-robots: error:` line on stderr holding `words`."""
    assert result.rc == 2, result
    assert result.stdout == "", result.stdout
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("jaxrl-robots: error: "), lines[0]
    for word in words:
        assert word in lines[0], lines[0]


def forced_devices_env(num_devices: int) -> dict:
    """This process's environment for a subprocess on the CPU with `num_devices` host devices (gloo
    collectives, for multi-process runs), without a compilation cache it may have inherited (the
    CLI's default one off too)."""
    env = dict(os.environ, JAX_PLATFORMS="cpu", JAX_CPU_COLLECTIVES_IMPLEMENTATION="gloo",
               XLA_FLAGS=f"--xla_force_host_platform_device_count={num_devices}", JAXRL_ROBOTS_CACHE_DIR="off")
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    return env


TINY_CARTPOLE_TOML = """
[env]
name = "cartpole"

[agent]
hidden = [16]

[replay]
capacity = 2000
batch_size = 32

[train]
num_envs = 8
total_env_steps = 800
chunk_env_steps = 400
learning_starts = 0
eval_envs = 2
eval_episodes = 1
"""
"""A cartpole experiment that compiles and runs in seconds: 8 envs, two chunks of 400 env steps,
learning from the first step, a greedy check of 2 episodes. Append lines to extend its [train]."""
