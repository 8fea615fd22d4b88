"""Export a trained greedy policy to the numpy-only file that `policy_runtime` runs on small CPUs.

`export_run(run_dir, path)` reads a run or results directory (as `jaxrl-robots eval` does) and
writes one `.npz` file: the policy network's weights as float32 arrays (a DQN's Q network, or a
DDPG-family actor, branched or not) and a JSON `meta` text (the layout is in `policy_runtime`'s
docstring). `meta` holds:

    format      "jaxrl-robots-policy-1"
    framework   {"name": "jaxrl-robots", "version": installed version or null, "jax_version"}
    env         {"name", "params" (the config's overrides), "obs_shape", "obs_dtype": "float32",
                 "obs_names": one name per observation slot where the env has `obs_names`, else null}
    action      {"type": "discrete", "num_actions"} or {"type": "box", "low", "high"} (per dimension)
    network     {"sizes": [obs_dim, hidden..., outputs], "layer_norm", "layer_norm_eps",
                 "activation": "relu", "head": {"type": "q"} or
                 {"type": "c51", "num_atoms", "v_min", "v_max"} or {"type": "actor"},
                 and for an actor "branch_layer" (0: one MLP; k: k shared layers, then a branch
                 per action dimension)}
    config      the run's whole resolved config (`config.to_dict`)
    check       {"num_obs", "max_abs_q_error"} (actor: "max_abs_action_error"): the exported
                file against `agent.q_values` (actor: `agent.policy`)

Before it writes, the export runs the file through the runtime on `CHECK_NUM_OBS` random
observations and refuses, with `ExportError`, a network whose Q-values (actions) the runtime does
not reproduce: a head or input transform added to the agent but not to the runtime fails here,
not on the robot.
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

from envs_mjx.core import find_hook
from jaxrl_robots import checkpoint, config, nets, policy_runtime, run
from jaxrl_robots.agents.ddpg import DDPG
from jaxrl_robots.agents.dqn import DQN
from jaxrl_robots.config import Config

CHECK_NUM_OBS = 256
CHECK_ATOL = 1e-4  # float32 Q-values (actions), summation order of two BLAS libraries apart
CHECK_RTOL = 1e-4


class ExportError(ValueError):
    """The policy cannot be exported (an agent or network the runtime does not run), or not to that path."""


def framework_version() -> str | None:
    """The installed version of the `jaxrl-robots` distribution; None when run from an uninstalled tree."""
    try:
        return importlib.metadata.version("jaxrl-robots")
    except importlib.metadata.PackageNotFoundError:
        return None


def head_meta(agent: DQN | DDPG) -> dict:
    """The output head: a DDPG-family actor, or a DQN's plain Q-values or C51 categorical distribution."""
    if isinstance(agent, DDPG):
        return {"type": "actor"}
    if not agent.options.distributional:
        return {"type": "q"}
    return {"type": "c51", "num_atoms": int(agent.agent.num_atoms), "v_min": float(agent.agent.v_min),
            "v_max": float(agent.agent.v_max)}


def network_sizes(agent: DQN | DDPG) -> list[int]:
    """[obs_dim, hidden..., outputs] of the agent's policy network (a DDPG-family agent's actor)."""
    if isinstance(agent, DDPG):
        return [agent.obs_dim, *agent.actor_widths, agent.action_dim]
    hidden = agent.agent.hidden
    if agent.options.dueling:  # exported folded (nets.fold_dueling): the streams side by side
        return [agent.obs_dim, *hidden[:-1], 2 * hidden[-1], agent.num_actions]
    return [agent.obs_dim, *hidden, agent.num_actions * head_meta(agent).get("num_atoms", 1)]


def _runtime_layer(layer: Any, name: str, fan_in: int, fan_out: int, norm: bool) -> policy_runtime.Layer:
    """One layer of params as a runtime layer; ExportError when its leaves or shapes are not those expected."""
    names = {"w", "b", "scale", "offset"} if norm else {"w", "b"}
    if not isinstance(layer, dict) or set(layer) != names:
        found = sorted(layer) if isinstance(layer, dict) else type(layer).__name__
        raise ExportError(f"cannot export {name}: it holds {found}, the runtime runs {sorted(names)}")
    arrays = {key: np.asarray(value, np.float32) for key, value in layer.items()}
    wanted = {"w": (fan_in, fan_out), "b": (fan_out,), "scale": (fan_out,), "offset": (fan_out,)}
    for key, x in arrays.items():
        if x.shape != wanted[key]:
            raise ExportError(f"cannot export {name}: {key} is {x.shape}, the agent's network needs {wanted[key]}")
    return policy_runtime.Layer(**arrays)


def _mlp_layers(params: Any, sizes: list[int], layer_norm: bool, first: int = 0, prefix: str = "") -> list:
    """An MLP's params (layers `first`.. of the network `sizes`, the last one linear) as runtime layers."""
    count = len(sizes) - 1
    if not isinstance(params, list) or len(params) != count:
        raise ExportError(f"cannot export these params: expected {prefix or 'an MLP'} of {count} layers {sizes}")
    return [_runtime_layer(layer, f"{prefix}layer {first + i}", fan_in, fan_out, layer_norm and i < count - 1)
            for i, (layer, fan_in, fan_out) in enumerate(zip(params, sizes[:-1], sizes[1:], strict=True))]


def network_layers(agent: Any, params: nets.Params) -> tuple[list[policy_runtime.Layer], list[list]]:
    """The params of a DQN's Q network or of a DDPG-family actor as runtime layers: (layers, branches);
    branches is [] unless the actor forks (then layers is the shared trunk). A dueling Q network is
    folded into the plain MLP of the same function (`nets.fold_dueling`). Refuses agents and
    params it does not know."""
    if not isinstance(agent, (DQN, DDPG)):
        raise ExportError(f"cannot export a {type(agent).__name__} agent: the numpy runtime runs DQN Q networks "
                          f"and DDPG-family actors only")
    sizes = network_sizes(agent)
    norm = agent.actor_norm if isinstance(agent, DDPG) else agent.agent.layer_norm
    branch_layer = agent.options.actor_branch_layer if isinstance(agent, DDPG) else 0
    if isinstance(agent, DQN) and agent.options.dueling:
        if norm:
            raise ExportError("cannot export a dueling network with layer norm: the numpy runtime runs plain "
                              "MLPs, and only a dueling network without layer norm folds into one")
        if not isinstance(params, dict) or set(params) != {"trunk", "value", "advantage"}:
            raise ExportError("cannot export these params: expected a dueling network {'advantage', 'trunk', 'value'}")
        params = nets.fold_dueling(params)
    if branch_layer == 0:
        return _mlp_layers(params, sizes, norm), []
    if not isinstance(params, dict) or set(params) != {"trunk", "heads"}:
        raise ExportError(f"cannot export these params: expected a branched actor {{'trunk', 'heads'}}, got "
                          f"{sorted(params) if isinstance(params, dict) else type(params).__name__}")
    trunk, heads = params["trunk"], params["heads"]
    if not isinstance(trunk, list) or len(trunk) != branch_layer:
        raise ExportError(f"cannot export these params: expected a trunk of {branch_layer} layers "
                          f"{sizes[:branch_layer + 1]}")
    if not isinstance(heads, (list, tuple)) or len(heads) != sizes[-1]:
        raise ExportError(f"cannot export these params: expected {sizes[-1]} branches, one per action dimension")
    layers = [_runtime_layer(layer, f"layer {i}", sizes[i], sizes[i + 1], norm) for i, layer in enumerate(trunk)]
    branch_sizes = [*sizes[branch_layer:-1], 1]
    branches = [_mlp_layers(list(head), branch_sizes, norm, branch_layer, f"branch {j} ")
                for j, head in enumerate(heads)]
    return layers, branches


def _obs_names(env: Any, obs_dim: int) -> list[str] | None:
    """`obs_names` of the env or of an env it wraps (AutoReset keeps the inner one as `.env`)."""
    names = find_hook(env, "obs_names")
    if names is None:
        return None
    names = [str(n) for n in names]
    if len(names) != obs_dim:
        raise ExportError(f"env {type(env).__name__}'s obs_names has {len(names)} names for {obs_dim} observations")
    return names


def policy_meta(cfg: Config, env: Any, agent: DQN | DDPG) -> dict:
    """The file's `meta` (without `check`) for an agent bound to `env` by `cfg`; see the module docstring."""
    network = {"sizes": network_sizes(agent), "layer_norm": agent.agent.layer_norm,
               "layer_norm_eps": nets.LAYER_NORM_EPS,
               "activation": "relu", "head": head_meta(agent)}
    if isinstance(agent, DDPG):
        action = {"type": "box", "low": list(agent.low), "high": list(agent.high)}
        network = {**network, "layer_norm": agent.actor_norm, "branch_layer": agent.options.actor_branch_layer}
    else:
        action = {"type": "discrete", "num_actions": agent.num_actions}
    return {
        "format": policy_runtime.FORMAT,
        "framework": {"name": "jaxrl-robots", "version": framework_version(), "jax_version": jax.__version__},
        "env": {"name": cfg.env.name, "params": cfg.env_params, "obs_shape": [agent.obs_dim], "obs_dtype": "float32",
                "obs_names": _obs_names(env, agent.obs_dim)},
        "action": action,
        "network": network,
        "config": config.to_dict(cfg),
    }


def check_against_agent(policy: policy_runtime.Policy, agent: DQN | DDPG, params: nets.Params,
                        key: jax.Array) -> float:
    """Max |runtime - agent| over CHECK_NUM_OBS standard-normal observations, of the Q-values (DQN)
    or the actions (DDPG family: `agent.policy`); ExportError past tolerance."""
    obs = jax.random.normal(key, (CHECK_NUM_OBS, agent.obs_dim), jnp.float32)
    actor = isinstance(agent, DDPG)
    with jax.default_matmul_precision("float32"):  # no TF32 or bf16 passes on accelerators
        want = np.asarray(agent.policy(params, obs) if actor else agent.q_values(params, obs))
    got = policy.act(np.asarray(obs)) if actor else policy.q_values(np.asarray(obs))
    what = "actions" if actor else "Q-values"
    if got.shape != want.shape:
        raise ExportError(f"the runtime's {what} have shape {got.shape}, the agent's {want.shape}")
    error = np.abs(got - want)
    if not np.all(error <= CHECK_ATOL + CHECK_RTOL * np.abs(want)):
        raise ExportError(f"the numpy runtime does not reproduce this agent's {what} (max error "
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


def file_arrays(layers: list[policy_runtime.Layer], meta: dict, support: np.ndarray | None,
                branches: list[list[policy_runtime.Layer]] = ()) -> dict[str, np.ndarray]:
    """The file's arrays by name: the meta JSON text, the layers' (and branches') weights and the c51 support."""
    arrays = {"meta": np.array(json.dumps(meta)), **policy_runtime.layer_arrays(layers, branches)}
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
    checkpoint.fsync_dir(path.parent)


def export_policy(path: str | Path, cfg: Config, env: Any, agent: Any, params: nets.Params) -> dict:
    """Check and write the greedy policy of `agent` with `params` to `path`; returns the written meta."""
    check_out_path(path)
    if getattr(agent, "action_mask", None) is not None:
        raise ExportError("dqn.action_mask = true: the exported runtime takes the argmax over all actions "
                          "and has no env to mask them; export a run trained without it")
    layers, branches = network_layers(agent, params)
    meta = policy_meta(cfg, env, agent)
    # The agent's own support, so the runtime takes the expectation over the very same atoms.
    support = np.asarray(agent.support, np.float32) if meta["network"]["head"]["type"] == "c51" else None
    policy = policy_runtime.Policy.from_arrays(file_arrays(layers, meta, support, branches))
    max_error = check_against_agent(policy, agent, params, jax.random.key(0))
    error_name = "max_abs_action_error" if isinstance(agent, DDPG) else "max_abs_q_error"
    meta = {**meta, "check": {"num_obs": CHECK_NUM_OBS, error_name: max_error}}
    write_arrays(path, file_arrays(layers, meta, support, branches))
    return meta


def export_run(run_dir: str | Path, path: str | Path) -> dict:
    """Export the policy of a run or results directory (config.toml and policy.npz) to `path`."""
    check_out_path(path)  # before building anything: a bad --out fails at once
    cfg, trainer, agent_state = run.load_policy(run_dir)
    params = getattr(agent_state, trainer.agent.policy_field)
    return export_policy(path, cfg, trainer.env, trainer.agent, params)
