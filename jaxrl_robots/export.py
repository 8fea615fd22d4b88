"""Export a trained greedy policy to the numpy-only file that `policy_runtime` runs on small CPUs.

`export_run(run_dir, path)` reads a run or results directory (as `jaxrl-robots eval` does) and
writes one `.npz` file: the Q network's weights as float32 arrays and a JSON `meta` text (the
layout is in `policy_runtime`'s docstring). `meta` holds:

    format      "jaxrl-robots-policy-1"
    framework   {"name": "jaxrl-robots", "version": installed version or null, "jax_version"}
    env         {"name", "params" (the config's overrides), "obs_shape", "obs_dtype": "float32",
                 "obs_names": one name per observation slot where the env has `obs_names`, else null}
    action      {"type": "discrete", "num_actions"}
    network     {"sizes": [obs_dim, hidden..., outputs], "layer_norm", "layer_norm_eps",
                 "activation": "relu", "head": {"type": "q"} or
                 {"type": "c51", "num_atoms", "v_min", "v_max"}}
    config      the run's whole resolved config (`config.to_dict`)
    check       {"num_obs", "max_abs_q_error"}: the exported file against `agent.q_values`

Before it writes, the export runs the file through the runtime on `CHECK_NUM_OBS` random
observations and refuses, with `ExportError`, a network whose Q-values the runtime does not
reproduce: a head or input transform added to the agent but not to the runtime fails here, not
on the robot.
"""

from __future__ import annotations

import importlib.metadata
import json
import os
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxrl_robots import config, nets, policy_runtime, run
from jaxrl_robots.agents.dqn import DQN
from jaxrl_robots.config import Config

CHECK_NUM_OBS = 256
CHECK_ATOL = 1e-4  # float32 Q-values, summation order of two BLAS libraries apart
CHECK_RTOL = 1e-4


class ExportError(ValueError):
    """The policy cannot be exported (an agent or network the runtime does not run), or not to that path."""


def framework_version() -> str | None:
    """The installed version of the `jaxrl-robots` distribution; None when run from an uninstalled tree."""
    try:
        return importlib.metadata.version("jaxrl-robots")
    except importlib.metadata.PackageNotFoundError:
        return None


def head_meta(agent: DQN) -> dict:
    """The output head of a DQN agent: plain Q-values or a C51 categorical distribution."""
    if not getattr(agent, "distributional", False):
        return {"type": "q"}
    return {"type": "c51", "num_atoms": int(agent.num_atoms), "v_min": float(agent.v_min),
            "v_max": float(agent.v_max)}


def network_layers(agent: Any, params: nets.Params) -> list[policy_runtime.Layer]:
    """The params of a DQN agent's MLP as runtime layers; refuses agents and params it does not know."""
    if not isinstance(agent, DQN):
        raise ExportError(f"cannot export a {type(agent).__name__} agent: the numpy runtime runs DQN Q networks only")
    head = head_meta(agent)
    outputs = agent.num_actions * head.get("num_atoms", 1)
    sizes = (agent.obs_dim, *agent.hidden, outputs)
    if not isinstance(params, list) or len(params) != len(sizes) - 1:
        raise ExportError(f"cannot export these params: expected an MLP of {len(sizes) - 1} layers {sizes}")
    layers = []
    for i, (layer, fan_in, fan_out) in enumerate(zip(params, sizes[:-1], sizes[1:], strict=True)):
        norm = agent.layer_norm and i < len(sizes) - 2
        names = {"w", "b", "scale", "offset"} if norm else {"w", "b"}
        if not isinstance(layer, dict) or set(layer) != names:
            found = sorted(layer) if isinstance(layer, dict) else type(layer).__name__
            raise ExportError(f"cannot export layer {i}: it holds {found}, the runtime runs {sorted(names)}")
        arrays = {name: np.asarray(value, np.float32) for name, value in layer.items()}
        wanted = {"w": (fan_in, fan_out), "b": (fan_out,), "scale": (fan_out,), "offset": (fan_out,)}
        for name, x in arrays.items():
            if x.shape != wanted[name]:
                raise ExportError(f"cannot export layer {i}: {name} is {x.shape}, the agent's network needs "
                                  f"{wanted[name]}")
        layers.append(policy_runtime.Layer(**arrays))
    return layers


def _obs_names(env: Any, obs_dim: int) -> list[str] | None:
    """`obs_names` of the env or of an env it wraps (AutoReset keeps the inner one as `.env`)."""
    while env is not None:
        names = getattr(env, "obs_names", None)
        if names is not None:
            names = [str(n) for n in names]
            if len(names) != obs_dim:
                raise ExportError(f"env {type(env).__name__} has {len(names)} obs_names for {obs_dim} observations")
            return names
        env = getattr(env, "env", None)
    return None


def policy_meta(cfg: Config, env: Any, agent: DQN) -> dict:
    """The file's `meta` (without `check`) for an agent bound to `env` by `cfg`; see the module docstring."""
    head = head_meta(agent)
    return {
        "format": policy_runtime.FORMAT,
        "framework": {"name": "jaxrl-robots", "version": framework_version(), "jax_version": jax.__version__},
        "env": {"name": cfg.env.name, "params": cfg.env_params, "obs_shape": [agent.obs_dim], "obs_dtype": "float32",
                "obs_names": _obs_names(env, agent.obs_dim)},
        "action": {"type": "discrete", "num_actions": agent.num_actions},
        "network": {"sizes": [agent.obs_dim, *agent.hidden, agent.num_actions * head.get("num_atoms", 1)],
                    "layer_norm": agent.layer_norm, "layer_norm_eps": nets.LAYER_NORM_EPS, "activation": "relu",
                    "head": head},
        "config": config.to_dict(cfg),
    }


def check_against_agent(policy: policy_runtime.Policy, agent: DQN, params: nets.Params, key: jax.Array) -> float:
    """Max |Q_runtime - Q_agent| over CHECK_NUM_OBS standard-normal observations; ExportError past tolerance."""
    obs = jax.random.normal(key, (CHECK_NUM_OBS, agent.obs_dim), jnp.float32)
    with jax.default_matmul_precision("float32"):  # no TF32 or bf16 passes on accelerators
        q_agent = np.asarray(agent.q_values(params, obs))
    q_runtime = policy.q_values(np.asarray(obs))
    if q_runtime.shape != q_agent.shape:
        raise ExportError(f"the runtime's Q-values have shape {q_runtime.shape}, the agent's {q_agent.shape}")
    error = np.abs(q_runtime - q_agent)
    if not np.all(error <= CHECK_ATOL + CHECK_RTOL * np.abs(q_agent)):
        raise ExportError(f"the numpy runtime does not reproduce this agent's Q-values (max error "
                          f"{float(error.max()):.3g}): its network has something the runtime does not run")
    return float(error.max())


def check_out_path(path: str | Path) -> Path:
    """`path` as a Path if a file can be written there; ExportError if its folder is missing or it is a folder."""
    path = Path(path)
    if path.is_dir():
        raise ExportError(f"--out {str(path)!r} is a directory; give a file name such as policy.npz")
    if not path.parent.is_dir():
        raise ExportError(f"--out {str(path)!r}: directory {str(path.parent)!r} does not exist")
    return path


def file_arrays(layers: list[policy_runtime.Layer], meta: dict, support: np.ndarray | None) -> dict[str, np.ndarray]:
    """The file's arrays by name: the meta JSON text, the layers' weights and the c51 support."""
    arrays = {"meta": np.array(json.dumps(meta)), **policy_runtime.layer_arrays(layers)}
    if support is not None:
        arrays["head/support"] = support
    return arrays


def write_arrays(path: str | Path, arrays: dict[str, np.ndarray]) -> None:
    """Write an .npz atomically (a temporary file in the same folder, then a rename), without pickle."""
    path = check_out_path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as f:  # a file object: np.savez would append ".npz" to a bare name
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def export_policy(path: str | Path, cfg: Config, env: Any, agent: Any, params: nets.Params) -> dict:
    """Check and write the greedy policy of `agent` with `params` to `path`; returns the written meta."""
    check_out_path(path)
    layers = network_layers(agent, params)
    meta = policy_meta(cfg, env, agent)
    # The agent's own support, so the runtime takes the expectation over the very same atoms.
    support = np.asarray(agent.support, np.float32) if meta["network"]["head"]["type"] == "c51" else None
    policy = policy_runtime.Policy.from_arrays(file_arrays(layers, meta, support))
    max_error = check_against_agent(policy, agent, params, jax.random.key(0))
    meta = {**meta, "check": {"num_obs": CHECK_NUM_OBS, "max_abs_q_error": max_error}}
    write_arrays(path, file_arrays(layers, meta, support))
    return meta


def export_run(run_dir: str | Path, path: str | Path) -> dict:
    """Export the policy of a run or results directory (config.toml and policy.npz) to `path`."""
    check_out_path(path)  # before building anything: a bad --out fails at once
    cfg, trainer, agent_state = run.load_policy(run_dir)
    params = getattr(agent_state, trainer.agent.policy_field)
    return export_policy(path, cfg, trainer.env, trainer.agent, params)
