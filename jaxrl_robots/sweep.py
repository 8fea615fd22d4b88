"""Sweeps: seeds x array-valued hyper-parameters as `vmap(train)`: an init program, then one per chunk.

Only fields that the agent reads as traced arrays (its hparams) may be swept; fields that set a
shape or pick a code path need a separate run. Member i uses `jax.random.key(seed_i)`, so it
equals a single `train` run with that seed and those hyper-parameters.

The member axis is laid over all devices (of all processes, after `init_distributed`) with a
`NamedSharding` on a 1-D mesh; `jit` propagates it through the program. When the members do not
divide evenly over the devices, copies of the last member fill the gap and their outputs are
dropped. A sweep directory holds:
    config.toml     the base config (before the grid's values)
    members.json    per member: seed, swept values, final metrics, env steps to the criterion
    aggregate.json  per grid point, over its seeds: mean, interquartile mean, bootstrap 95 % interval
    metrics.json    the per-chunk metrics of every member, (K, num_chunks) per name
    summary.json    what ran where: devices, processes, padding, compile and wall times, and `compile`:
                    each program's compile seconds and persistent-cache hit (`run.compile_report`)
    sweep.png       greedy success vs env steps per grid point, mean and min-max spread over seeds
    sensitivity.png (a grid only) final greedy success and return against each swept field's value
    members/I/      member I as a run directory that `jaxrl-robots eval` reads: config.toml (the
                    base config with the member's seed and values), policy.npz (the last chunk's
                    policy, or with `train.keep_best` its best chunk's, chosen inside the program as
                    a single run chooses it) and metrics.jsonl; with `train.policy_history`
                    also policies/chunk_K.npz, every chunk's policy
Until the sweep finishes it also holds sweep_members.json (the members) and, on one process,
sweep_checkpoint.npz: every member's carry after the last finished chunk, saved atomically at each
chunk boundary, from which `jaxrl-robots sweep --resume DIR` continues bit for bit; both are removed
once the results are written.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from jaxrl_robots import checkpoint, config, run
from jaxrl_robots.config import Config, ConfigError
from jaxrl_robots.loop import Trainer
from jaxrl_robots.run import CONFIG_FILE, POLICY_FILE, build, check_memory, dump_toml, save_history
from jaxrl_robots.run import METRICS_FILE as RUN_METRICS_FILE

MEMBERS_FILE = "members.json"
AGGREGATE_FILE = "aggregate.json"
METRICS_FILE = "metrics.json"
SUMMARY_FILE = "summary.json"
FIGURE_FILE = "sweep.png"
SENSITIVITY_FILE = "sensitivity.png"
MEMBERS_DIR = "members"
SPEC_FILE = "sweep_members.json"  # until the sweep finishes: its members, for --resume
CHECKPOINT_FILE = "sweep_checkpoint.npz"  # until it finishes: every member's carry after the last chunk
SENSITIVITY_METRICS = (("final_eval_success_rate", "final greedy success", 1.0),
                       ("final_eval_mean_return", "final greedy return", None))
MESH_AXIS = "members"
FINAL_METRICS = ("eval_success_rate", "train_success_rate", "eval_mean_return")
BOOTSTRAP_RESAMPLES = 1000
BOOTSTRAP_SEED = 0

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


def _field_value(cfg: Config, name: str, value: float) -> float | int:
    """A grid value as the config field `name` holds it (an int field takes whole numbers as ints)."""
    section, field = name.split(".")
    is_int = isinstance(getattr(getattr(cfg, section), field), int)
    return int(value) if is_int and float(value).is_integer() else value


def members(cfg: Config, seeds: Sequence[int], grid: dict[str, Sequence[float]]) -> list[Member]:
    """The cartesian product of seeds and grid values; refuses fields that are not traced
    (`config.traced_fields` of the config's algo)."""
    traced = config.traced_fields(cfg.agent.algo)
    for name, values in grid.items():
        if name not in traced:
            raise ConfigError(
                f"--grid {name}: not sweepable in one program (it sets a shape or a code path, or is unknown); "
                f"sweepable fields are {', '.join(traced)}; run a separate sweep for each value instead"
            )
        section, field = name.split(".")
        for v in values:  # each value must pass the config's own validation
            config.replace(cfg, **{section: {field: _field_value(cfg, name, v)}})
    names = list(grid)
    out = []
    for combo in itertools.product(*(grid[n] for n in names)):
        for seed in seeds:
            out.append(Member(seed=int(seed), values=tuple(zip(names, combo, strict=True))))
    return out


def program_config(cfg: Config, sweep: Sequence[Member]) -> Config:
    """The config to build the members' program from: `cfg`, with agent.obs_features raised to the
    largest swept value. The Trainer compiles the input masking in only when the config sets that
    field, and `build` then checks the largest value against the observation width."""
    largest = max([cfg.agent.obs_features, *(int(v) for m in sweep for name, v in m.values
                                              if name == "agent.obs_features")])
    return cfg if largest == cfg.agent.obs_features else config.replace(cfg, agent={"obs_features": largest})


def stack_inputs(cfg: Config, hparams: Any, sweep: Sequence[Member]) -> tuple[jax.Array, Any]:
    """Keys (K,) and hparams with leaves (K,) for the members of a program built from `cfg` (for a
    sweep over agent.obs_features, `program_config`'s)."""
    traced = config.traced_fields(cfg.agent.algo)
    if program_config(cfg, sweep) != cfg:
        raise ConfigError("the sweep varies agent.obs_features: build its program from sweep.program_config")
    keys = jnp.stack([jax.random.key(m.seed) for m in sweep])

    def member_hparams(m: Member):
        changes = {traced[name]: jnp.asarray(v, jnp.float32) for name, v in m.values}
        return hparams.replace(**changes)

    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *[member_hparams(m) for m in sweep])
    return keys, stacked


# ---- running: one compiled program, members laid over the devices ---------------------------


@dataclasses.dataclass(frozen=True)
class SweepResult:
    """What a sweep brings back to the host, padding dropped; leaves have a leading (K,) axis."""

    params: Any  # the members' kept policy params (`Trainer.train_kept`), numpy leaves (K, ...)
    policy_chunk: np.ndarray  # (K,) int32, the chunk each member's kept policy comes from
    history: Any  # with train.policy_history: every chunk's policy params, leaves (K, num_chunks, ...); else None
    metrics: dict[str, np.ndarray]  # per-chunk metrics, (K, num_chunks) float32
    num_padded: int  # copies of the last member added to fill the devices (their outputs dropped)
    num_devices: int  # devices the member axis was laid over (all processes together)
    compile_s: float  # lowering and compiling the program
    run_s: float  # running it, to results on the host
    compile: dict | None = None  # `run.compile_report` of the init and chunk programs


def init_distributed(coordinator: str, num_processes: int, process_id: int, timeout_s: int) -> None:
    """Join a multi-host sweep; call before anything touches a device. Afterwards `jax.devices()` is global.

    `timeout_s` bounds the wait for the other processes, so a missing one fails the run instead of
    hanging it; a process lost mid-run is caught by the runtime's heartbeat.
    """
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes,
                               process_id=process_id, initialization_timeout=timeout_s)


def member_mesh(devices: Sequence[jax.Device] | None = None) -> Mesh:
    """A 1-D mesh named `MESH_AXIS` over `devices` (default: all devices of all processes)."""
    return Mesh(np.asarray(jax.devices() if devices is None else list(devices)), (MESH_AXIS,))


def num_padding(num_members: int, num_devices: int) -> int:
    """Members to add so that the member axis divides evenly over the devices."""
    return -num_members % num_devices


def pad_members(tree: Any, num_padded: int) -> Any:
    """Append `num_padded` copies of the last member along the leading axis of every leaf."""
    if num_padded == 0:
        return tree
    return jax.tree.map(lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], num_padded, axis=0)]), tree)


def to_host(tree: Any) -> Any:
    """Numpy copies of arrays that may live on other processes' devices (gathered over processes)."""
    if jax.process_count() > 1:
        return multihost_utils.process_allgather(tree, tiled=True)
    return jax.tree.map(np.asarray, jax.device_get(tree))


def _sweep_bar(t: Any, num_members: int, chunks_done: int):
    """A tqdm bar over every member's env steps (`train.total_env_steps` each), on stderr."""
    from tqdm import tqdm

    per_chunk = num_members * t.chunk_env_steps
    return tqdm(total=num_members * t.total_env_steps, initial=chunks_done * per_chunk, unit="step",
                unit_scale=True, desc=f"sweep of {num_members}", dynamic_ncols=True)


def member_programs(trainer: Trainer, impl: Any) -> tuple[Callable, Callable]:
    """A sweep's two programs, to jit: `init_members(key_data (K, ...) uint32, hparams (K,)) -> carry`
    (`Trainer.init_kept` of each member, the keys' raw data wrapped as `impl` keys) and
    `chunk_members(carry, hparams, chunk () int32) -> (carry, (metrics, history))`
    (`Trainer.chunk_kept`, every leaf with a leading (K,) member axis)."""

    def init_members(key_data: jax.Array, member_hparams: Any) -> tuple:
        return jax.vmap(trainer.init_kept)(jax.random.wrap_key_data(key_data, impl=impl), member_hparams)

    def chunk_members(carry: tuple, member_hparams: Any, chunk: jax.Array) -> tuple:
        return jax.vmap(trainer.chunk_kept, in_axes=(0, 0, None))(carry, member_hparams, chunk)

    return init_members, chunk_members


def run_sweep(trainer: Trainer, keys: jax.Array, hparams: Any, mesh: Mesh | None = None,
              checkpoint_path: Path | None = None, progress: bool = False) -> SweepResult:
    """`vmap(trainer.train_kept)` over the members, the member axis sharded over `mesh`: an init
    program (`Trainer.init_kept`), then one program per chunk (`Trainer.chunk_kept`).

    keys: (K,) typed PRNG keys; hparams: leaves (K,), as `stack_inputs` returns them (the same on
    every process of a multi-host sweep). Only the kept params and the metrics come back to the
    host, so the members' replay buffers never leave the devices, except with `checkpoint_path`
    (one process only): there the whole carry and the metrics so far are saved after every chunk,
    and a sweep whose file is there continues from it (`sweep --resume`), bit for bit as if it had
    not stopped. `progress`: one bar for the whole sweep (all members' env steps), between chunks.
    """
    mesh = member_mesh() if mesh is None else mesh
    num_members = keys.shape[0]
    padded = num_padding(num_members, mesh.size)
    members_sharding = NamedSharding(mesh, P(MESH_AXIS))
    # A typed key array shards on one process but not onto another process's devices (device_put
    # takes only plain host arrays there), so the raw key data travels and is wrapped in the program.
    impl = jax.random.key_impl(keys)
    host_inputs = jax.tree.map(np.asarray, pad_members((jax.random.key_data(keys), hparams), padded))
    key_data, member_hparams = jax.device_put(host_inputs, members_sharding)

    init_members, chunk_members = member_programs(trainer, impl)
    start = time.perf_counter()
    # Each device trains its own members, with no collectives in the compiled programs (checked on
    # CPU with 4 devices). The outputs are placed as the inputs are: left to propagation, a leaf that
    # no input reaches (a fresh replay buffer) comes out replicated, every device holding all the
    # members' copies, and the second chunk's carry then differs in layout from the first's, so jit
    # compiles the chunk again. Compiled ahead here (what compile_s times); the calls below find
    # them in jit's cache.
    init = jax.jit(init_members, out_shardings=members_sharding)
    step = jax.jit(chunk_members, out_shardings=members_sharding)
    init_lowered, init_lower_s = run.timed_lower(init, key_data, member_hparams)
    init_compiled, init_record = run.timed_compile(init_lowered, init_lower_s)
    per_chunk, history = [], []
    resume = checkpoint_path is not None and checkpoint_path.is_file()
    init_s = time.perf_counter() - start
    if resume:
        chunk_info = jax.eval_shape(chunk_members, init_lowered.out_info, member_hparams, jnp.zeros((), jnp.int32))
        # Placed as init places a fresh carry, so the chunk program below is the fresh sweep's (and
        # a resumed sweep finds it in the compilation cache).
        carry, per_chunk, history = load_sweep_checkpoint(checkpoint_path, init_lowered.out_info, chunk_info[1],
                                                          init_compiled.output_shardings)
    else:
        carry = init(key_data, member_hparams)
    compile_start = time.perf_counter()
    # Lowered for the carry as it is (its layout included), or jit would compile the chunk again.
    _, chunk_record = run.timed_compile(*run.timed_lower(step, carry, member_hparams, jnp.zeros((), jnp.int32)))
    compiled_at = time.perf_counter()
    compile_s = init_s + compiled_at - compile_start
    bar = _sweep_bar(trainer.cfg.train, num_members, len(per_chunk)) if progress else None
    # A signal is noted and acted on after the chunk's checkpoint: raised from the handler, it could
    # land inside native code that swallows it, and the sweep would run on to the end.
    flag = run.SignalFlag() if checkpoint_path is not None else None
    try:
        for chunk in range(len(per_chunk), trainer.cfg.train.num_chunks):
            carry, (metrics, chunk_history) = step(carry, member_hparams, jnp.asarray(chunk, jnp.int32))
            per_chunk.append(to_host(metrics))
            if bar is not None:
                bar.update(num_members * trainer.cfg.train.chunk_env_steps)
                # The real members only: padding copies of the last one would weigh it twice.
                mean = float(np.mean(per_chunk[-1]["eval_success_rate"][:num_members]))
                bar.set_postfix(greedy_mean=f"{mean:.2f}")
            if chunk_history is not None:
                history.append(to_host(chunk_history))
            if checkpoint_path is not None:
                save_sweep_checkpoint(checkpoint_path, carry, per_chunk, history)
            if flag is not None and flag.signum is not None and chunk < trainer.cfg.train.num_chunks - 1:
                raise run.Interrupted(run.exit_code(flag.signum), checkpoint_path.parent)
    finally:
        if flag is not None:
            flag.restore()
        if bar is not None:
            bar.close()
    _, (params, policy_chunk, _, _) = carry
    params, policy_chunk = to_host((params, policy_chunk))
    metrics = {k: np.stack([m[k] for m in per_chunk], axis=1) for k in per_chunk[0]}
    history = jax.tree.map(lambda *xs: np.stack(xs, axis=1), *history) if history else None
    done_at = time.perf_counter()
    params, policy_chunk, metrics, history = jax.tree.map(lambda x: x[:num_members],
                                                          (params, policy_chunk, metrics, history))
    return SweepResult(params=params, policy_chunk=policy_chunk, history=history, metrics=metrics, num_padded=padded,
                       num_devices=mesh.size,
                       compile_s=compile_s, run_s=done_at - compiled_at,
                       compile=run.compile_report({"init": init_record, "chunk": chunk_record}, compile_s))


def save_sweep_checkpoint(path: Path, carry: Any, per_chunk: list[dict], history: list) -> None:
    """The members' whole carry after the last chunk in `per_chunk`, with every chunk's metrics
    ({name: (K,)} each) and policy history so far, as one atomic checkpoint."""
    tree = {"carry": carry, "metrics": per_chunk, "history": history}  # the carry's keys stay typed keys
    checkpoint.save(path, tree, meta={"chunks_done": len(per_chunk)})


def load_sweep_checkpoint(path: Path, carry_info: Any, chunk_out_info: Any, sharding: Any) -> tuple:
    """`save_sweep_checkpoint`'s (carry on the members' devices, per-chunk metrics, history);
    `sharding`: one for the whole carry, or a pytree of them matching it."""
    done = int(checkpoint.read_meta(path)["chunks_done"])
    metrics_info, history_info = chunk_out_info
    template = {"carry": carry_info, "metrics": [metrics_info] * done,
                "history": [history_info] * done if history_info is not None else []}
    tree = checkpoint.load(path, template)
    carry = jax.device_put(tree["carry"], sharding)
    as_numpy = lambda t: jax.tree.map(np.asarray, t)  # noqa: E731
    return carry, [as_numpy(m) for m in tree["metrics"]], [as_numpy(h) for h in tree["history"]]


# ---- results: per member, per grid point --------------------------------------------------------


def steps_to_criterion(env_steps: np.ndarray, eval_success_rate: np.ndarray, stop_success: float) -> float | None:
    """Env steps at the end of the first chunk whose greedy success reaches `stop_success`.

    env_steps, eval_success_rate: (num_chunks,). None when no chunk reaches it or the criterion is
    off (`stop_success` = 0).
    """
    if stop_success <= 0:
        return None
    reached = np.flatnonzero(config.at_least(eval_success_rate, stop_success))
    return float(env_steps[reached[0]]) if reached.size else None


def member_rows(sweep: Sequence[Member], metrics: dict[str, np.ndarray], stop_success: float) -> list[dict]:
    """One row per member: seed, swept values, final metrics and env steps to the criterion."""
    rows = []
    for i, m in enumerate(sweep):
        rows.append({
            "member": i,
            "seed": m.seed,
            "values": dict(m.values),
            **{f"final_{k}": float(metrics[k][i, -1]) for k in FINAL_METRICS},
            "env_steps_to_criterion": steps_to_criterion(metrics["env_steps"][i], metrics["eval_success_rate"][i],
                                                         stop_success),
        })
    return rows


def interquartile_mean(x: Sequence[float]) -> float:
    """Mean of the middle half: drops floor(n/4) values at each end (as scipy's trim_mean(x, 0.25))."""
    x = np.sort(np.asarray(x, np.float64))
    cut = len(x) // 4
    return float(np.mean(x[cut:len(x) - cut]))


def bootstrap_interval(x: Sequence[float], resamples: int = BOOTSTRAP_RESAMPLES,
                       seed: int = BOOTSTRAP_SEED) -> tuple[float, float]:
    """Percentile bootstrap 95 % interval of the mean, from a fixed numpy RNG (the same every call)."""
    x = np.asarray(x, np.float64)
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, len(x), size=(resamples, len(x)))].mean(axis=1)
    low, high = np.percentile(means, [2.5, 97.5])
    return float(low), float(high)


def summarise(x: Sequence[float]) -> dict:
    """Mean, interquartile mean and bootstrap 95 % interval of the mean over seeds; None if x is empty."""
    if len(x) == 0:
        return {"n": 0, "mean": None, "iqm": None, "ci95": None}
    return {"n": len(x), "mean": float(np.mean(x)), "iqm": interquartile_mean(x), "ci95": list(bootstrap_interval(x))}


def aggregate(rows: Sequence[dict]) -> list[dict]:
    """Per grid point (members with the same swept values), the spread over its seeds.

    The env steps to the criterion are summarised over the members that reached it; `reached`
    counts them.
    """
    points: dict[tuple, list[dict]] = {}
    for row in rows:
        points.setdefault(tuple(row["values"].items()), []).append(row)
    out = []
    for values, group in points.items():
        reached = [r["env_steps_to_criterion"] for r in group if r["env_steps_to_criterion"] is not None]
        out.append({
            "values": dict(values),
            "seeds": [r["seed"] for r in group],
            **{f"final_{k}": summarise([r[f"final_{k}"] for r in group]) for k in FINAL_METRICS},
            "env_steps_to_criterion": {"reached": len(reached), **summarise(reached)},
        })
    return out


def sensitivity_panels(rows: Sequence[dict]) -> list[dict]:
    """The panels of the sensitivity figure (`plots.plot_sensitivity`) from the member rows.

    One column per swept field with at least two values, one row per metric of
    `SENSITIVITY_METRICS`; within a panel one line per combination of the other swept fields, with
    the field's values on x (log scale when all are positive and span more than 4x) and each
    member's final metric as a seed. Empty when nothing was swept (seeds only).
    """
    fields = [f for f in rows[0]["values"] if len({r["values"][f] for r in rows}) > 1] if rows else []
    panels = []
    for col, field in enumerate(fields):
        xs = sorted({r["values"][field] for r in rows})
        log_x = xs[0] > 0 and xs[-1] / xs[0] > 4
        groups: dict[str, list[dict]] = {}
        for r in rows:
            others = {k: v for k, v in r["values"].items() if k != field}
            groups.setdefault(point_label(others) if others else "", []).append(r)
        for row, (key, label, ymax) in enumerate(SENSITIVITY_METRICS):
            series = {}
            for name, group in groups.items():
                per_x = [[r[key] for r in group if r["values"][field] == x] for x in xs]
                seeds = min(len(v) for v in per_x)
                series[name] = (xs, [v[:seeds] for v in per_x])
            panels.append({"field": field, "metric": label, "row": row, "col": col, "log_x": log_x,
                           "ymax": ymax, "series": series})
    return panels


def point_label(values: dict) -> str:
    return ", ".join(f"{k}={v:g}" for k, v in values.items()) or "all members"


def format_table(points: Sequence[dict], stop_success: float) -> str:
    """The aggregate as a fixed-width text table, one line per grid point."""
    num = lambda v, spec=".3f": "-" if v is None else format(v, spec)  # noqa: E731
    width = max([len("grid point")] + [len(point_label(p["values"])) for p in points])
    criterion = f"steps to {stop_success:g}" if stop_success > 0 else "steps to criterion (off)"
    header = ["grid point".ljust(width), "seeds", "greedy mean", "IQM", "95% CI".ljust(14), "train mean",
              "greedy return", f"{criterion}: reached, mean"]
    lines = ["  ".join(header)]
    for p in points:
        s = p["final_eval_success_rate"]
        ci = "-" if s["ci95"] is None else f"[{s['ci95'][0]:.3f}, {s['ci95'][1]:.3f}]"
        c = p["env_steps_to_criterion"]
        cells = [point_label(p["values"]).ljust(width), f"{len(p['seeds']):>5}", num(s["mean"]).rjust(11),
                 num(s["iqm"]).rjust(5), ci.ljust(14), num(p["final_train_success_rate"]["mean"]).rjust(10),
                 num(p["final_eval_mean_return"]["mean"]).rjust(13), f"{c['reached']}/{len(p['seeds'])}, "
                 f"{num(c['mean'], '.4g')}"]
        lines.append("  ".join(cells))
    return "\n".join(lines)


def train_seeds(cfg: Config, seeds: Sequence[int]) -> tuple[list[list[dict]], float]:
    """The seeds of one config as one vmapped program on the default device (what the figure
    scripts of `experiments/` run): per seed, its list of per-chunk metric rows; and the wall
    time of the program, compile included."""
    trainer, hparams = build(cfg)
    keys, hps = stack_inputs(cfg, hparams, members(cfg, seeds, {}))
    start = time.perf_counter()
    _, metrics = jax.block_until_ready(jax.jit(jax.vmap(trainer.train))(keys, hps))
    wall = time.perf_counter() - start
    metrics = {k: np.asarray(v) for k, v in jax.device_get(metrics).items()}
    chunks = range(cfg.train.num_chunks)
    return [[{k: float(v[i, c]) for k, v in metrics.items()} for c in chunks] for i in range(len(seeds))], wall


# ---- the sweep directory ------------------------------------------------------------------------


def prepare_dir(out_dir: Path, cfg: Config, sweep: Sequence[Member] = ()) -> None:
    """Create an empty sweep directory holding the base config and the members (what `--resume`
    rebuilds the sweep from); refuses a non-empty one."""
    if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
        raise ConfigError(f"sweep directory {str(out_dir)!r} exists and is not empty; pick another --out")
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / CONFIG_FILE).write_text(dump_toml(cfg), encoding="utf-8")
    spec = [{"seed": m.seed, "values": [list(v) for v in m.values]} for m in sweep]
    (out_dir / SPEC_FILE).write_text(json.dumps({"members": spec}) + "\n", encoding="utf-8")


def load_dir(out_dir: Path) -> tuple[Config, list[Member]]:
    """The base config and members of a sweep directory that `--resume` continues."""
    if not (out_dir / CONFIG_FILE).is_file() or not (out_dir / SPEC_FILE).is_file():
        done = (out_dir / SUMMARY_FILE).is_file()
        raise ConfigError(f"{str(out_dir)!r} is " + ("a finished sweep; nothing to resume" if done else
                          f"not a sweep directory to resume (no {CONFIG_FILE} and {SPEC_FILE})"))
    cfg = config.load(out_dir / CONFIG_FILE)
    try:
        spec = json.loads((out_dir / SPEC_FILE).read_text(encoding="utf-8"))["members"]
        sweep = [Member(seed=int(m["seed"]), values=tuple((str(n), float(v)) for n, v in m["values"])) for m in spec]
    except (ValueError, KeyError, TypeError) as err:
        raise ConfigError(f"{str(out_dir / SPEC_FILE)!r} is corrupt ({err})") from None
    return cfg, sweep


def train_sweep(cfg: Config, sweep: Sequence[Member], out_dir: Path | None,
                progress: bool = False) -> tuple[dict, list[dict]]:
    """Run the members of `sweep` as one program; returns the summary and the per-grid-point aggregate.

    With `out_dir` (made by `prepare_dir`), also writes the result files there; a multi-host sweep
    passes it on process 0 only, so every result is written once. `progress`: a bar over the chunks.
    """
    start = time.perf_counter()
    program = program_config(cfg, sweep)
    trainer, hparams = build(program)
    keys, stacked = stack_inputs(program, hparams, sweep)
    template = jax.eval_shape(trainer.init, jax.random.key(0), hparams)
    check_memory(program, template, members=len(sweep) + num_padding(len(sweep), jax.device_count()))
    # Checkpoints at chunk boundaries where one process holds every member.
    saved = out_dir / CHECKPOINT_FILE if out_dir is not None and jax.process_count() == 1 else None
    result = run_sweep(trainer, keys, stacked, checkpoint_path=saved, progress=progress)
    wall_s = time.perf_counter() - start
    rows = member_rows(sweep, result.metrics, cfg.train.stop_success)
    for row, chunk in zip(rows, result.policy_chunk, strict=True):
        row["policy_chunk"] = int(chunk)
        row["policy_eval_success_rate"] = float(result.metrics["eval_success_rate"][row["member"], chunk])
        row["policy_dir"] = f"{MEMBERS_DIR}/{row['member']}"
    points = aggregate(rows)
    summary = {
        "env": cfg.env.name,
        "algo": cfg.agent.algo,
        "double": cfg.dqn.double,
        "num_members": len(sweep),
        "seeds": sorted({m.seed for m in sweep}),
        "grid": {name: sorted({v for m in sweep for n, v in m.values if n == name}) for name, _ in sweep[0].values},
        "stop_success": cfg.train.stop_success,
        "keep_best": cfg.train.keep_best,
        "env_steps_per_member": cfg.train.total_env_steps,
        "device": jax.devices()[0].device_kind,
        "num_devices": result.num_devices,
        "num_processes": jax.process_count(),
        "num_padded": result.num_padded,
        "compile_s": result.compile_s,
        "compile": result.compile,
        "run_s": result.run_s,
        "wall_s": wall_s,  # build, compile and run, to the results on the host
    }
    if out_dir is not None:
        write_results(out_dir, cfg, sweep, result, rows, points, summary)
        for name in (CHECKPOINT_FILE, SPEC_FILE):  # a finished sweep has nothing to resume
            (out_dir / name).unlink(missing_ok=True)
    return summary, points


def member_config(cfg: Config, member: Member) -> Config:
    """The config of one member as a single run: the base config with its seed and swept values."""
    changes: dict[str, dict] = {"train": {"seed": member.seed}}
    for name, value in member.values:
        section, field = name.split(".")
        changes.setdefault(section, {})[field] = _field_value(cfg, name, value)
    return config.replace(cfg, **changes)


def write_member_dirs(out_dir: Path, cfg: Config, sweep: Sequence[Member], result: SweepResult) -> None:
    """members/I/ for every member: config.toml, policy.npz and metrics.jsonl, as a run directory."""
    for i, m in enumerate(sweep):
        member_dir = out_dir / MEMBERS_DIR / str(i)
        member_dir.mkdir(parents=True)
        (member_dir / CONFIG_FILE).write_text(dump_toml(member_config(cfg, m)), encoding="utf-8")
        chunk = int(result.policy_chunk[i])
        params = jax.tree.map(lambda x: x[i], result.params)  # noqa: B023 (used at once)
        checkpoint.save(member_dir / POLICY_FILE, params,
                        meta={"env": cfg.env.name, "algo": cfg.agent.algo, "chunk": chunk, "sweep_member": i})
        # No per-chunk wall times: the members ran as one program.
        rows = [{"chunk": c, **{k: float(v[i, c]) for k, v in result.metrics.items()}}
                for c in range(result.metrics["env_steps"].shape[1])]
        if result.history is not None:
            save_history(member_dir, jax.tree.map(lambda x: x[i], result.history),  # noqa: B023
                         {"env": cfg.env.name, "algo": cfg.agent.algo, "sweep_member": i})
        (member_dir / RUN_METRICS_FILE).write_text("".join(json.dumps(r) + "\n" for r in rows), encoding="utf-8")


def write_results(out_dir: Path, cfg: Config, sweep: Sequence[Member], result: SweepResult, rows: list[dict],
                  points: list[dict], summary: dict) -> None:
    """The JSON files and the figure of a finished sweep (see the module docstring)."""

    def dump(name: str, obj: Any) -> None:
        (out_dir / name).write_text(json.dumps(obj, indent=1) + "\n", encoding="utf-8")

    dump(MEMBERS_FILE, rows)
    bootstrap = {"resamples": BOOTSTRAP_RESAMPLES, "seed": BOOTSTRAP_SEED, "of": "the mean, percentile interval"}
    dump(AGGREGATE_FILE, {"stop_success": cfg.train.stop_success, "bootstrap": bootstrap, "points": points})
    members_index = [{"seed": m.seed, "values": dict(m.values)} for m in sweep]
    dump(METRICS_FILE, {"members": members_index, "metrics": {k: v.tolist() for k, v in result.metrics.items()}})
    dump(SUMMARY_FILE, summary)
    write_member_dirs(out_dir, cfg, sweep, result)

    from jaxrl_robots.plots import plot_sensitivity, plot_sweep  # matplotlib only where a figure is drawn

    curves = {}
    for p in points:
        idx = [r["member"] for r in rows if r["values"] == p["values"]]
        curves[point_label(p["values"])] = result.metrics["eval_success_rate"][idx]
    env_steps = result.metrics["env_steps"][0]
    title = (f"{cfg.env.name}: {cfg.agent.algo}{' (double)' if cfg.dqn.double else ''}, "
             f"{len(sweep) // len(points)} seeds per point")
    plot_sweep(env_steps, curves, out_dir / FIGURE_FILE, title)
    panels = sensitivity_panels(rows)
    if panels:
        plot_sensitivity(panels, out_dir / SENSITIVITY_FILE, title)
