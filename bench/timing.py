"""Timing a compiled program the way every bench script reports it (compile apart, best of repeats),
and the pieces the env benches share: a random-action env rollout, a MuJoCo C rollout rate, a record's
header, and the results file of a device and day that the `python -m bench` subcommands share."""

from __future__ import annotations

import datetime
import importlib.metadata
import json
import os
import re
import time
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from envs_mjx.core import ActionSpace, Discrete, step_batch

RESULTS_DIR = Path(__file__).resolve().parent / "results"


def compile_and_best(run: Callable[[jax.Array], object], repeats: int = 3) -> tuple[float, float]:
    """(seconds of the first call, compile included; best of `repeats` later calls), each on a fresh key.

    run: a jitted function of a PRNG key; the clock stops when its outputs are ready.
    """
    start = time.perf_counter()
    jax.block_until_ready(run(jax.random.key(0)))
    first_s = time.perf_counter() - start
    times = []
    for i in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(run(jax.random.key(i + 1)))
        times.append(time.perf_counter() - start)
    return first_s, min(times)


def make_random_actions(space: ActionSpace) -> Callable[[jax.Array, int], jax.Array]:
    """(key, num_envs) -> actions drawn uniformly from `space`, batched: Discrete (num_envs,) int32
    indices by `jax.random.randint`; Box (num_envs, *shape) float32 in [low, high]."""
    if isinstance(space, Discrete):
        return lambda key, num_envs: jax.random.randint(key, (num_envs,), 0, space.n)
    low, high = (jnp.asarray(b, jnp.float32) for b in (space.low, space.high))
    return lambda key, num_envs: jax.random.uniform(key, (num_envs, *space.shape), minval=low, maxval=high)


def make_env_rollout(env, num_envs: int, steps: int):
    """jit: key -> episodes ended, over `steps` auto-reset steps of `num_envs` envs under uniform
    random actions of the env's action space (`make_random_actions`); reset included, one `lax.scan`.
    env: an AutoReset."""
    random_actions = make_random_actions(env.spec.action)

    def run(key):
        state = jax.vmap(env.reset)(jax.random.split(key, num_envs))

        def body(carry, key_t):
            carry = step_batch(env, carry, random_actions(key_t, num_envs))
            return carry, jnp.sum(carry.metrics["done"])

        _, done = jax.lax.scan(body, state, jax.random.split(key, steps))
        return jnp.sum(done)

    return jax.jit(run)


def time_env(env, num_envs: int, steps: int) -> dict:
    """Compile seconds and best-of-3 env steps/s of `make_env_rollout`."""
    compile_s, best_s = compile_and_best(make_env_rollout(env, num_envs, steps))
    return {"num_envs": num_envs, "steps": steps, "compile_s": compile_s, "best_s": best_s,
            "env_steps_per_s": num_envs * steps / best_s}


def mujoco_rollout_rate(model, control, threads: int) -> float:
    """Physics steps/s of `mujoco.rollout` of control (B, T, nu) open-loop from the model's
    initial state on `threads` threads, after a short warm-up of the thread pool."""
    data = [mujoco.MjData(model) for _ in range(threads)]
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state0 = np.zeros(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, data[0], state0, spec)
    initial = np.repeat(state0[None], control.shape[0], axis=0)
    mj_rollout.rollout(model, data, initial[:1], control[:1, :10])
    start = time.perf_counter()
    mj_rollout.rollout(model, data, initial, control)
    return control.shape[0] * control.shape[1] / (time.perf_counter() - start)


def run_header() -> dict:
    """Device kind, library versions, float dtype and matmul precision: the head of every record."""
    return {"device": jax.devices()[0].device_kind, "jax": jax.__version__, "mujoco": mujoco.__version__,
            "mujoco_mjx": importlib.metadata.version("mujoco-mjx"), "float": str(jnp.zeros(()).dtype),
            "matmul_precision": str(jax.config.jax_default_matmul_precision)}


def mjx_vs_c_record(config, records: list[dict], single: float, c_actions: int, multi: float, threads: int,
                    batch: int, steps: int) -> dict:
    """The record of an MJX env-only bench against MuJoCo C on the same model: the header, the
    env's physics settings, the MJX sizes, both C rates and the best MJX size's ratio to each."""
    best = max(r["env_steps_per_s"] for r in records)
    return {
        **run_header(),
        "substeps": config.substeps, "timestep_s": config.timestep_s, "solver_iterations": config.solver_iterations,
        "mjx": records,
        "c_mj_step_1_thread": {"env_steps_per_s": single, "actions": c_actions},
        "c_rollout": {"env_steps_per_s": multi, "threads": threads, "batch": batch, "actions": steps},
        "ratio_mjx_best_to_c_1_thread": best / single,
        "ratio_mjx_best_to_c_rollout": best / multi,
    }


def device_slug(device_kind: str) -> str:
    """A file-name form of a device kind: "NVIDIA H100 80GB HBM3" -> "nvidia-h100-80gb-hbm3", "cpu" -> "cpu"."""
    return re.sub(r"[^a-z0-9]+", "-", device_kind.lower()).strip("-")


def results_path(out: str | None = None) -> Path:
    """The results file of this device and day: `out` if it names a .json file, else
    `<out or bench/results>/<device slug>-<ISO date>.json`."""
    if out is not None and out.endswith(".json"):
        return Path(out)
    name = f"{device_slug(jax.devices()[0].device_kind)}-{datetime.date.today().isoformat()}.json"
    return (Path(out) if out is not None else RESULTS_DIR) / name


def update_results(path: Path, section: str, name: str, entry: dict, same: str = "num_envs") -> dict:
    """Put `entry` at `data[section][name]` of the JSON file at `path`, its `records` merged with the
    file's earlier ones there, and write the file back.

    A record replaces an earlier one with the same value of `same`; the others stay, sorted by it.
    The entry's other keys replace the earlier ones. Other sections and names are kept, so several
    runs on one device and day share one file. The file is replaced atomically (a run killed while
    writing leaves the previous one). Returns the data written.
    """
    data = json.loads(path.read_text()) if path.exists() else {}
    earlier = data.get(section, {}).get(name)
    earlier_records = earlier.get("records", []) if isinstance(earlier, dict) else []
    kept = {r[same]: r for r in earlier_records if isinstance(r, dict) and same in r}
    kept.update({r[same]: r for r in entry.get("records", [])})
    data.setdefault(section, {})[name] = {**entry, "records": [kept[k] for k in sorted(kept)]}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    os.replace(tmp, path)
    return data
