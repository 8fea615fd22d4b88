"""The thin runner around a pure `Trainer`: the chunk loop, progress, signals, resume, eval.

A run directory's files, what each holds and how each is written, are `jaxrl_robots.rundir`'s
(`RunDir`; its names, CONFIG_FILE, POLICY_FILE, `read_metrics`, `save_history`, ..., are importable
from here too); `train` is the chunk loop that decides what goes in them and when.

The host touches the compiled program only between chunks. A chunk's files are written on a
background thread while the next chunk computes (`BackgroundWriter`); metrics.jsonl may then hold
one row more than the checkpoint after a crash (or a torn last line after a kill mid-append), and
`--resume` drops rows past the checkpoint. The process training in a directory holds an exclusive
`flock` on it (`RunLock`): a second one exits at once. Once the chunk loop runs, SIGINT and
SIGTERM set a flag: the runner finishes the chunk, waits for its checkpoint, and exits with 130 or
143. Before that (building, compiling, the first init) they stop at once (`signals_raise`).

Faults never cost a good file. After each chunk one small program (`finite_flags`) checks that the
chunk's loss, the agent's params and its optimiser state are finite; if not, the run stops with
`NonFiniteError` (exit 3) before writing anything of that chunk, and summary.json says why. A run
stopped by a signal or an error before any checkpoint was written leaves no directory behind; a
directory without a checkpoint and without a finished chunk (a SIGKILL during the first chunk)
`--resume`s from the beginning. A run refuses up front (`check_memory`) a train state larger than
the memory of the device it would live on.

With `train.shard_envs`, one run's N envs are laid over all devices (`env_shardings`): the env
states are split on their leading axis, everything else (params, optimiser, replay, key) is
replicated, and `jit` keeps that layout from chunk to chunk. With a closed-form env the numbers
are those of the unsharded run up to the summation order of the per-chunk statistics; with an MJX
env the physics rounds differently at another per-device batch size (float32, about 1e-6 from the
first step), and the run diverges from the unsharded one as another seed would.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import functools
import math
import os
import re
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import monitoring
from jax.experimental.compilation_cache import compilation_cache
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

import envs_mjx
from envs_mjx.core import find_hook
from jaxrl_robots import checkpoint, config
from jaxrl_robots import loggers as loggers_module
from jaxrl_robots.agents import make_agent
from jaxrl_robots.config import Config, ConfigError
from jaxrl_robots.evaluate import make_evaluate
from jaxrl_robots.loop import Trainer, make_train
from jaxrl_robots.rundir import CHECKPOINT_FILE as CHECKPOINT_FILE
from jaxrl_robots.rundir import CONFIG_FILE as CONFIG_FILE
from jaxrl_robots.rundir import CURVE_FILE as CURVE_FILE
from jaxrl_robots.rundir import HISTORY_DIR as HISTORY_DIR
from jaxrl_robots.rundir import METRICS_FILE as METRICS_FILE
from jaxrl_robots.rundir import POLICY_FILE as POLICY_FILE
from jaxrl_robots.rundir import SUMMARY_FILE as SUMMARY_FILE
from jaxrl_robots.rundir import BackgroundWriter as BackgroundWriter
from jaxrl_robots.rundir import RunDir
from jaxrl_robots.rundir import RunLock as RunLock
from jaxrl_robots.rundir import append_metrics as append_metrics
from jaxrl_robots.rundir import dump_toml as dump_toml
from jaxrl_robots.rundir import history_file as history_file
from jaxrl_robots.rundir import load_run_config as load_run_config
from jaxrl_robots.rundir import read_metrics as read_metrics
from jaxrl_robots.rundir import save_history as save_history
from jaxrl_robots.rundir import write_text as write_text

ENV_AXIS = "envs"
# Host CPUs from which `warm_up` compiles the two chunk programs side by side. On a 2-core CPU
# XLA's compile of one program already takes both cores, so side by side gains nothing there; a
# many-core GPU host compiles the two faster together.
PARALLEL_COMPILE_CPUS = 4


class Interrupted(Exception):
    """Training stopped on a signal; `exit_code` is 130 (SIGINT) or 143 (SIGTERM). `early`: before
    the chunk loop (nothing to keep; what is still compiling in the background may be abandoned)."""

    def __init__(self, exit_code: int, run_dir: Path | None, message: str | None = None, early: bool = False):
        super().__init__(message or f"interrupted; checkpoint written to {run_dir}")
        self.exit_code = exit_code
        self.run_dir = run_dir
        self.early = early


class NonFiniteError(RuntimeError):
    """A chunk's loss, params or optimiser state went NaN or inf, or a policy file holds them (exit 3)."""

    exit_code = 3


def exit_code(signum: int) -> int:
    return 130 if signum == signal.SIGINT else 143


@contextlib.contextmanager
def signals_raise():
    """SIGINT and SIGTERM raise `Interrupted` (early) at once inside the block, instead of a
    KeyboardInterrupt traceback or a silent kill; the previous handlers are put back after."""

    def handle(signum, frame):
        del frame
        raise Interrupted(exit_code(signum), None, "interrupted", early=True)

    old = {s: signal.signal(s, handle) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)


FINITE_QUANTITIES = ("loss", "params", "optimiser state")


def finite_flags(agent_state: Any, loss_sum: jax.Array) -> jax.Array:
    """(3,) bool, as FINITE_QUANTITIES: whether the chunk's summed loss (), every float leaf of the
    agent's networks and every float leaf of its optimiser state are finite (one fused reduction)."""
    groups: dict[bool, list] = {False: [jnp.ones((), bool)], True: [jnp.ones((), bool)]}
    for path, x in jax.tree_util.tree_flatten_with_path(agent_state)[0]:
        if jnp.issubdtype(x.dtype, jnp.inexact):
            groups["opt" in jax.tree_util.keystr(path)].append(jnp.all(jnp.isfinite(x)))
    return jnp.stack([jnp.isfinite(loss_sum), jnp.all(jnp.stack(groups[False])), jnp.all(jnp.stack(groups[True]))])


_finite_flags = jax.jit(finite_flags)


def non_finite(flags: Any) -> list[str]:
    """The names of the quantities `finite_flags` found non-finite ([] when all are finite)."""
    return [name for name, ok in zip(FINITE_QUANTITIES, np.asarray(flags), strict=True) if not ok]


def all_finite(tree: Any) -> bool:
    """Whether every float leaf of `tree` is finite (host check, for files read back)."""
    return all(bool(np.all(np.isfinite(np.asarray(x)))) for x in jax.tree.leaves(tree)
               if jnp.issubdtype(x.dtype, jnp.inexact))


def tree_bytes(tree: Any) -> int:
    """Bytes of a pytree of arrays or `ShapeDtypeStruct`s (a PRNG key: its two uint32 words)."""
    total = 0
    for x in jax.tree.leaves(tree):
        itemsize = 8 if jnp.issubdtype(x.dtype, jax.dtypes.prng_key) else np.dtype(x.dtype).itemsize
        total += math.prod(x.shape) * itemsize
    return total


def available_memory(device: jax.Device | None = None) -> tuple[int | None, str]:
    """(bytes free, what they are) on `device` (default the first): device memory from its
    `memory_stats` on an accelerator, else the host's MemAvailable; None when unknown."""
    device = device or jax.devices()[0]
    if device.platform != "cpu":
        stats = device.memory_stats() or {}
        if "bytes_limit" in stats:
            return stats["bytes_limit"] - stats.get("bytes_in_use", 0), f"{device.device_kind} memory"
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024, "host memory available"
    except OSError:
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"), "host memory available"
    except (ValueError, OSError):
        return None, "host memory"


# A chunk's program reads one train state and writes the next (nothing is donated), so at least
# two live at once.
STATE_COPIES = 2


def check_memory(cfg: Config, template: Any, members: int = 1, available: tuple[int | None, str] | None = None
                 ) -> None:
    """ConfigError, naming the field that sizes most of it, when `members` runs' train states
    (`template`, STATE_COPIES each) exceed the memory of the device they would live on."""
    free, where = available or available_memory()
    state = tree_bytes(template)
    need = STATE_COPIES * members * state
    if free is None or need <= free:
        return
    replay_bytes, env_bytes = tree_bytes(template.replay), tree_bytes(template.env_state)
    if replay_bytes >= env_bytes:
        r = cfg.replay
        wins = r.kind == "two_bucket" and r.win_capacity > r.capacity
        field, value = ("replay.win_capacity", r.win_capacity) if wins else ("replay.capacity", r.capacity)
    else:
        field, value = "train.num_envs", cfg.train.num_envs
    def gb(n: int) -> str:
        return next(f"{n / scale:.3g} {unit}" for scale, unit in ((1e9, "GB"), (1e6, "MB"), (1, "bytes"))
                    if n >= scale or unit == "bytes")

    who = f"{members} members' " if members > 1 else ""
    raise ConfigError(f"{field} = {value}: {who}{STATE_COPIES} copies of the train state need about {gb(need)} "
                      f"(replay {gb(replay_bytes)}, envs {gb(env_bytes)} each), more than the {gb(free)} of {where}")


def check_params_message(message: str, cfg: Config) -> str:
    """An env's error about the check's settings (`env.params` with `env.check_params` over them,
    the training env's having passed) naming each setting by the table it came from."""
    for name in dict(cfg.env.check_params):
        message = re.sub(rf"\benv\.params\.{re.escape(name)}\b", f"env.check_params.{name}", message)
    return message if "env.check_params" in message else f"env.check_params: {message}"


def build(cfg: Config) -> tuple[Trainer, Any]:
    """Env, agent and trainer of a config; bad env names or settings become `ConfigError`s."""
    try:
        env = envs_mjx.make(cfg.env.name, **cfg.env_params)
    except (envs_mjx.UnknownEnvError, TypeError, ValueError) as err:
        raise ConfigError(str(err)) from None
    check_env = None
    if cfg.env.check_params:
        try:
            check_env = envs_mjx.make(cfg.env.name, **cfg.check_env_params)
        except (envs_mjx.UnknownEnvError, TypeError, ValueError) as err:
            raise ConfigError(check_params_message(str(err), cfg)) from None
    agent, hparams = make_agent(cfg, env.spec)
    return make_train(env, agent, cfg, check_env), hparams


def state_template(trainer: Trainer, hparams: Any):
    return jax.eval_shape(trainer.init, jax.random.key(0), hparams)


def policy_template(trainer: Trainer):
    return getattr(jax.eval_shape(trainer.agent.init, jax.random.key(0)), trainer.agent.policy_field)


def env_shardings(template: Any, devices: list | None = None) -> Any:
    """Shardings of a TrainState (or its template) with the env states split over `devices`
    (default: all) on their leading (N,) axis and every other leaf replicated."""
    mesh = Mesh(np.asarray(jax.devices() if devices is None else devices), (ENV_AXIS,))
    replicated, split = NamedSharding(mesh, P()), NamedSharding(mesh, P(ENV_AXIS))
    shardings = jax.tree.map(lambda _: replicated, template)
    return dataclasses.replace(shardings, env_state=jax.tree.map(lambda _: split, template.env_state))


# ---- compiling: the persistent cache, and what each program's compile cost ------------------------

# JAX's monitoring events for a compile that consulted the persistent cache, and for one it served.
CACHE_REQUEST_EVENT = "/jax/compilation_cache/compile_requests_use_cache"
CACHE_HIT_EVENT = "/jax/compilation_cache/cache_hits"
# The JAX options `enable_compilation_cache` sets (and `compilation_cache_at` puts back).
CACHE_OPTIONS = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs",
                 "jax_persistent_cache_min_entry_size_bytes")
# `counts` on a thread: the cache events of the compile `timed_compile` runs there. JAX reports them
# on the compiling thread, so programs compiling side by side (`warm_up`) keep their own.
_compiling = threading.local()


def _count_cache_event(event: str, **_: Any) -> None:
    counts = getattr(_compiling, "counts", None)
    if counts is not None and event in counts:
        counts[event] += 1


monitoring.register_event_listener(_count_cache_event)


def default_cache_dir() -> Path:
    """$XDG_CACHE_HOME/jaxrl-robots/xla, or ~/.cache/jaxrl-robots/xla where XDG_CACHE_HOME is unset
    or relative (which the XDG spec says to ignore)."""
    base = os.environ.get("XDG_CACHE_HOME", "")
    return (Path(base) if os.path.isabs(base) else Path.home() / ".cache") / "jaxrl-robots" / "xla"


def enable_compilation_cache(path: str | Path | None) -> None:
    """Save every program compiled from now on in `path` (JAX's persistent compilation cache) and
    load it from there when the same program compiles again, in this process or a later one; None
    turns the cache off. Small programs are kept too (JAX's defaults skip those compiled in under a
    second). JAX's cache key covers the program's HLO, the jax and XLA versions, the devices and
    the compile options, so a changed program, another jax or another GPU compiles afresh.

    The CLI calls this for `train`, `sweep` and `eval`; importing the library changes nothing."""
    compilation_cache.reset_cache()  # JAX settles on a directory at its first compile: settle again
    jax.config.update("jax_compilation_cache_dir", None if path is None else str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)  # no size floor, nor one JAX picks


@contextlib.contextmanager
def compilation_cache_at(path: str | Path | None):
    """`enable_compilation_cache(path)` inside the block; JAX's previous settings are put back after."""
    previous = {name: getattr(jax.config, name) for name in CACHE_OPTIONS}
    enable_compilation_cache(path)
    try:
        yield
    finally:
        compilation_cache.reset_cache()
        for name, value in previous.items():
            jax.config.update(name, value)


def timed_lower(jitted: Any, *args: Any) -> tuple[Any, float]:
    """`jitted.lower(*args)` (trace and lower; args may be `ShapeDtypeStruct`s) and its seconds."""
    start = time.perf_counter()
    lowered = jitted.lower(*args)
    return lowered, time.perf_counter() - start


def timed_compile(lowered: Any, lower_s: float) -> tuple[Any, dict]:
    """`lowered.compile()` and the program's record for summary.json: `lower_s` (as given),
    `compile_s`, and `cache_hit`, whether XLA's executable was loaded from the persistent cache
    instead of compiled (false with the cache off). `jit` finds the executable in its own cache
    when the program is later called for the same shapes and layouts."""
    counts = {CACHE_REQUEST_EVENT: 0, CACHE_HIT_EVENT: 0}
    _compiling.counts = counts
    start = time.perf_counter()
    try:
        compiled = lowered.compile()
    finally:
        _compiling.counts = None
    compile_s = time.perf_counter() - start
    hit = 0 < counts[CACHE_HIT_EVENT] == counts[CACHE_REQUEST_EVENT]
    return compiled, {"lower_s": lower_s, "compile_s": compile_s, "cache_hit": hit}


def compile_report(programs: dict[str, dict], wall_s: float) -> dict:
    """summary.json's "compile": `programs` (name: `timed_compile`'s record), their summed
    `lower_s` and `compile_s`, `wall_s` from the first lowering to the last compile (programs
    compile side by side, so it may be less than the sum), `cache_hits` (programs loaded from the
    persistent cache) and `cache_dir` (null: no cache)."""
    return {"programs": programs,
            "lower_s": sum(r["lower_s"] for r in programs.values()),
            "compile_s": sum(r["compile_s"] for r in programs.values()),
            "wall_s": wall_s,
            "cache_hits": sum(r["cache_hit"] for r in programs.values()),
            "cache_dir": jax.config.jax_compilation_cache_dir if jax.config.jax_enable_compilation_cache else None}


def compile_line(report: dict) -> str:
    """The stderr line after compiling, from `compile_report`."""
    n = len(report["programs"])
    cached = (f"{report['cache_hits']} from the cache" if report["cache_dir"] is not None
              else "no compilation cache")
    return f"jaxrl-robots: compiled {n} program{'s' if n != 1 else ''} in {report['wall_s']:.1f} s ({cached})"


@dataclasses.dataclass(frozen=True)
class Programs:
    """The jitted programs of a run (`compile_steps`) and the state's shardings (None unsharded)."""

    init: Any  # (key, hparams) -> TrainState
    run_iterations: Any  # (state, hparams) -> (state, sums, key_eval): a chunk's training
    report: Any  # (agent_state, iteration, sums, key_eval) -> metrics: its greedy check
    shardings: Any


def compile_steps(trainer: Trainer, template: Any, shard_envs: bool) -> Programs:
    """The jitted programs of a run. A chunk is two programs, `Trainer.run_iterations` then
    `Trainer.report`, which compute what `Trainer.run_chunk` does (bit for bit on the CPU,
    tests/test_run_programs.py): two programs can compile side by side (`warm_up`), where one
    cannot be split."""
    if not shard_envs:
        return Programs(jax.jit(trainer.init), jax.jit(trainer.run_iterations), jax.jit(trainer.report), None)
    devices = jax.device_count()
    if trainer.cfg.train.num_envs % devices:
        raise ConfigError(f"train.shard_envs: train.num_envs = {trainer.cfg.train.num_envs} is not a multiple of "
                          f"the {devices} devices; use a multiple, or shard_envs = false")
    shardings = env_shardings(template)
    init = jax.jit(trainer.init, out_shardings=shardings)
    replicated = shardings.iteration  # as every leaf but the env states'
    # The sums' and the key's layout explicit too: `warm_up` lowers `report` for the layouts it names.
    run_iterations = jax.jit(trainer.run_iterations, in_shardings=(shardings, None),
                             out_shardings=(shardings, replicated, replicated))
    return Programs(init, run_iterations, jax.jit(trainer.report), shardings)


@dataclasses.dataclass(frozen=True)
class WarmUp:
    """What `warm_up` compiled."""

    programs: dict[str, dict]  # name: `timed_compile`'s record, for run_iterations, report, finite_flags
    done_at: float  # time.perf_counter() when the last of them was compiled


def warm_up(programs: Programs, template: Any, hparams: Any) -> concurrent.futures.Future:
    """Compile a chunk's two programs and the finite check (`finite_flags`) for `template` on
    background threads (XLA releases the GIL while it compiles), so that the caller's `init` and
    the compilation overlap; `jit` then finds them in its cache. `run_iterations` starts compiling
    as soon as it is lowered, while the other two are traced and lowered. With at least
    `PARALLEL_COMPILE_CPUS` host CPUs the three compile side by side, else one after another.
    `result()` returns a `WarmUp` or raises what compiling raised."""

    if programs.shardings is not None:  # the layout the calls will have, or jit compiles them again
        template = jax.tree.map(lambda x, s: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=s), template,
                                programs.shardings)

    def work() -> WarmUp:
        iterations = timed_lower(programs.run_iterations, template, hparams)
        with concurrent.futures.ThreadPoolExecutor(2) as pool:
            # The largest program compiles (or loads from the cache) while the others are traced
            # and lowered here: XLA releases the GIL while it compiles.
            first = pool.submit(timed_compile, *iterations)
            state, sums, key_eval = iterations[0].out_info
            lowered = {"report": timed_lower(programs.report, state.agent, state.iteration, sums, key_eval),
                       "finite_flags": timed_lower(_finite_flags, state.agent, sums["loss_sum"])}
            if (os.cpu_count() or 1) < PARALLEL_COMPILE_CPUS:  # one compile at a time
                first.result()
                others = {name: timed_compile(*low)[1] for name, low in lowered.items()}
            else:
                futures = {name: pool.submit(timed_compile, *low) for name, low in lowered.items()}
                others = {name: f.result()[1] for name, f in futures.items()}
            records = {"run_iterations": first.result()[1], **others}
        return WarmUp(records, time.perf_counter())

    pool = concurrent.futures.ThreadPoolExecutor(1)
    future = pool.submit(work)
    pool.shutdown(wait=False)
    return future


class SignalFlag:
    """Remembers the first SIGINT/SIGTERM instead of raising, until `restore`."""

    def __init__(self):
        self.signum = None
        self._old = {s: signal.signal(s, self._handle) for s in (signal.SIGINT, signal.SIGTERM)}

    def _handle(self, signum, frame):
        del frame
        self.signum = signum

    def restore(self):
        for s, handler in self._old.items():
            signal.signal(s, handler)


def check_score(row: dict) -> tuple[float, float]:
    """How `train.keep_best` ranks a chunk: greedy success rate first, then greedy mean return."""
    return row["eval_success_rate"], row["eval_mean_return"]


def best_chunk(rows: list[dict]) -> dict | None:
    """The row of the best chunk by `check_score`, the earliest among equals; None for no rows."""
    best = None
    for row in rows:
        if best is None or check_score(row) > check_score(best):
            best = row
    return best


class FinishedChunks:
    """What a run's finished chunks add up to: their metrics rows in order, the row whose policy
    policy.npz holds (`best`), and the first to meet the stop criterion and the training window's."""

    def __init__(self, t: config.TrainConfig):
        self._t = t
        self.rows: list[dict] = []
        self.best: dict | None = None
        self.time_to_target: float | None = None  # wall_s of the first row meeting `t.reached_stop`
        self.window_reached: dict | None = None  # the first row whose training window met stop_train_success

    def keeps(self, row: dict) -> bool:
        """Whether policy.npz is to hold `row`'s chunk's policy: every chunk's, or with
        `train.keep_best` one that ranks above the best so far (`check_score`)."""
        return not self._t.keep_best or self.best is None or check_score(row) > check_score(self.best)

    def add(self, row: dict) -> bool:
        """Count a finished chunk's row; whether it meets the stop criterion."""
        if self.keeps(row):
            self.best = row
        self.rows.append(row)
        reached = self._t.reached_stop(row["eval_success_rate"], row["eval_mean_return"],
                                       row.get("train_window_peak", -math.inf))
        if reached and self.time_to_target is None:
            self.time_to_target = row["wall_s"]
        if self.window_reached is None and row.get("train_window_reached_episodes", -1.0) >= 0:
            self.window_reached = row
        return reached


class ProgressBar:
    """The run's progress bar over its env steps on stderr (tqdm), or none (`show` false); `line`
    writes a line above it, or alone on stderr without it."""

    def __init__(self, cfg: Config, first_chunk: int, show: bool):
        self._steps = cfg.train.chunk_env_steps
        self._compile = ""
        self._bar = None
        if show:
            from tqdm import tqdm

            self._bar = tqdm(total=cfg.train.total_env_steps, initial=first_chunk * self._steps, unit="step",
                             unit_scale=True, desc=cfg.env.name, dynamic_ncols=True)

    def line(self, text: str) -> None:
        if self._bar is not None:
            self._bar.write(text, file=sys.stderr)
        else:
            print(text, file=sys.stderr, flush=True)

    def compiled(self, report: dict) -> None:
        """The compile line (`compile_line` of `compile_report`'s `report`), and the bar's compile field."""
        self.line(compile_line(report))
        self._compile = f"{report['wall_s']:.1f}s ({report['cache_hits']}/{len(report['programs'])} cached)"

    def chunk(self, row: dict) -> None:
        """Advance by a finished chunk, showing its metrics row's rates."""
        if self._bar is None:
            return
        self._bar.update(self._steps)
        self._bar.set_postfix(steps_per_s=f"{self._steps / row['chunk_s']:.3g}",
                              success=f"{row['train_success_rate']:.2f}",
                              window=f"{row['train_window_success']:.2f}",
                              greedy=f"{row['eval_success_rate']:.2f}",
                              greedy_return=f"{row['eval_mean_return']:.4g}", compile=self._compile)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


def load_history(run_dir: str | Path) -> list[tuple[int, Any]]:
    """(chunk, agent state with that chunk's policy) for every policies/chunk_K.npz of a run, in order."""
    _, trainer, agent_state = load_policy(run_dir)
    out = []
    for path in RunDir(run_dir).history_files():
        params = checkpoint.load(path, policy_template(trainer))
        chunk = int(checkpoint.read_meta(path)["chunk"])
        out.append((chunk, dataclasses.replace(agent_state, **{trainer.agent.policy_field: params})))
    return out


def train(cfg: Config | None, run_dir: str | Path, resume: bool = False, progress: bool = True,
          log: tuple[str, ...] | list[str] = ()) -> dict:
    """Train (or resume) a run in `run_dir`; returns the summary dict also written to summary.json.

    With `resume`, the config is read from the run directory and `cfg` must be None. `log` names
    loggers of `jaxrl_robots.loggers` ("tensorboard", "wandb") that get each chunk's row too. Raises
    `NonFiniteError` when a chunk goes non-finite (its files unwritten), `Interrupted` on a signal.
    """
    start = time.perf_counter()
    rd = RunDir(run_dir)
    lock = created = None
    if resume:
        cfg = rd.load_config()
        lock = rd.lock()
    try:
        trainer, hparams = build(cfg)
        template = state_template(trainer, hparams)
        check_memory(cfg, template)
        programs = compile_steps(trainer, template, cfg.train.shard_envs)  # refuses before any file
        loggers_module.check(log)
        if not resume:
            rd.check_new()
            created = not rd.path.exists()
            # config.toml before the lock: a kill in between leaves an empty folder or one that resumes.
            rd.create(cfg)
            lock = rd.lock()
        return _train_in(cfg, rd, trainer, hparams, template, programs, start, progress, log)
    except BaseException as err:
        if created and not rd.has_checkpoint() and not isinstance(err, NonFiniteError):
            # Nothing finished: leave nothing (a later `--out` of the same name starts afresh).
            rd.remove()
            if isinstance(err, Interrupted):
                raise Interrupted(err.exit_code, None, f"interrupted before the first chunk finished; removed "
                                  f"{rd.path}", early=True) from None
        raise
    finally:
        if lock is not None:
            lock.close()


def _train_in(cfg: Config, rd: RunDir, trainer: Trainer, hparams: Any, template: Any, programs: Programs,
              start: float, progress: bool, log: tuple[str, ...] | list[str]) -> dict:
    """`train`'s chunk loop in a run directory holding its config.toml (and lock)."""
    state, wall_before = (None, 0.0) if rd.starts_afresh() else rd.load_checkpoint(template)
    # After every check of the input: a refused run prints only its error.
    print(f"jaxrl-robots: training {cfg.env.name} in {rd.path}", file=sys.stderr, flush=True)

    t = cfg.train
    compile_start = time.perf_counter()
    compiled = warm_up(programs, template, hparams)  # after the checks above: an error exits at once
    state, records, init_done_at = _start_state(programs, state, t.seed, hparams, compile_start)
    first_chunk = int(state.iteration) // t.chunk_iterations
    done = FinishedChunks(t)
    for row in rd.read_metrics(first_chunk):
        done.add(row)
    rd.write_metrics(done.rows)

    loggers = loggers_module.make_loggers(log, rd.path, rd.path.name, config.to_dict(cfg))
    bar = ProgressBar(cfg, first_chunk, progress)
    warm = compiled.result()  # compile errors surface here
    compile_summary = compile_report({**records, **warm.programs}, max(warm.done_at, init_done_at) - compile_start)
    bar.compiled(compile_summary)
    flag = SignalFlag()
    writer = BackgroundWriter()
    stopped_early = False
    failure = None
    try:
        for chunk in range(first_chunk, t.num_chunks):
            state, row, failure = _run_chunk(programs, state, hparams, chunk, t, done.rows)
            if failure is not None:
                break
            row["wall_s"] = wall = wall_before + time.perf_counter() - start
            meta = {"env": cfg.env.name, "algo": cfg.agent.algo}
            writer.submit(functools.partial(rd.write_chunk, state, getattr(state.agent, trainer.agent.policy_field),
                                            chunk, wall, meta if t.policy_history else None,
                                            {**meta, "chunk": chunk} if done.keeps(row) else None))
            rd.append_metrics(row)
            for logger in loggers:
                logger.log(row)
            reached = done.add(row)
            bar.chunk(row)
            if flag.signum is not None and chunk < t.num_chunks - 1:  # after the last chunk: just finish
                writer.wait()
                raise Interrupted(exit_code(flag.signum), rd.path)
            if reached:
                stopped_early = chunk < t.num_chunks - 1
                break
    finally:
        try:
            writer.close()  # the last chunk's files are on disk before anything returns or raises
        finally:
            flag.restore()
            for logger in loggers:
                logger.close()
            bar.close()
        if done.rows:
            rd.plot(done.rows, f"{cfg.env.name}: {cfg.agent.algo}{' (double)' if cfg.dqn.double else ''}")

    summary = run_summary(cfg, done, stopped_early, wall_before + time.perf_counter() - start, compile_summary)
    if failure is not None:
        summary["error"] = str(failure)
    rd.write_summary(summary)
    if failure is not None:
        raise failure
    return summary


def _start_state(programs: Programs, state: Any, seed: int, hparams: Any, compile_start: float
                 ) -> tuple[Any, dict, float]:
    """The TrainState the chunk loop starts from: a checkpoint's `state` laid out as the programs
    expect, or where `state` is None `init`'s from `seed`, compiled here. With init's compile record
    ({"init": ...}, {} when not compiled) and when that compile finished (else `compile_start`)."""
    if state is not None:
        return (state if programs.shardings is None else jax.device_put(state, programs.shardings)), {}, compile_start
    key_init = jax.random.key(seed)
    init, record = timed_compile(*timed_lower(programs.init, key_init, hparams))
    init_done_at = time.perf_counter()
    return init(key_init, hparams), {"init": record}, init_done_at


def _run_chunk(programs: Programs, state: Any, hparams: Any, chunk: int, t: config.TrainConfig, rows: list[dict]
               ) -> tuple[Any, dict | None, NonFiniteError | None]:
    """Chunk `chunk` from `state`: (next state, its metrics row up to `iterations_s`, None), or
    (next state, None, the error to stop with) where it went non-finite; `rows`: the finished chunks'."""
    chunk_start = time.perf_counter()
    state, sums, key_eval = programs.run_iterations(state, hparams)
    # Waited for before the report is dispatched: on a GPU the report's dispatch (a while loop,
    # the check's roll-out) returned only after both programs had run, hiding the split.
    jax.block_until_ready(sums)
    iterations_s = time.perf_counter() - chunk_start
    failure = check_chunk_finite(state.agent, sums, chunk, t.chunk_env_steps, rows)
    if failure is not None:
        return state, None, failure
    metrics = programs.report(state.agent, state.iteration, sums, key_eval)
    metrics = {k: float(v) for k, v in jax.device_get(metrics).items()}
    chunk_s = time.perf_counter() - chunk_start
    return state, {"chunk": chunk, **metrics, "chunk_s": chunk_s, "iterations_s": iterations_s}, None


def run_summary(cfg: Config, done: FinishedChunks, stopped_early: bool, wall_s: float, compile_summary: dict
                ) -> dict:
    """summary.json of a run whose finished chunks are `done`; `wall_s` over all its processes."""
    t = cfg.train
    rows, best, window_reached = done.rows, done.best, done.window_reached
    last = rows[-1] if rows else {}
    return {
        "env": cfg.env.name,
        "algo": cfg.agent.algo,
        "double": cfg.dqn.double,
        "seed": t.seed,
        "device": jax.devices()[0].device_kind,
        "env_devices": jax.device_count() if t.shard_envs else 1,  # devices the N envs were laid over
        "env_steps": last.get("env_steps", 0.0),
        "episodes": sum(r["episodes"] for r in rows),
        "final_eval_success_rate": last.get("eval_success_rate"),
        "final_train_success_rate": last.get("train_success_rate"),
        "final_train_window_success": last.get("train_window_success"),
        "policy_chunk": best["chunk"] if best else None,  # the chunk policy.npz holds
        "policy_eval_success_rate": best["eval_success_rate"] if best else None,
        "policy_eval_mean_return": best["eval_mean_return"] if best else None,
        "stop_success": t.stop_success,
        "stop_return": t.stop_return if t.stop_return > -math.inf else None,
        "stopped_early": stopped_early,
        "time_to_stop_success_s": done.time_to_target,
        "stop_train_success": t.stop_train_success,
        # The first iteration whose last train.train_window training episodes reached stop_train_success;
        # wall_s is its chunk's end
        "train_window_reached": None if window_reached is None else {
            "episodes": window_reached["train_window_reached_episodes"],
            "env_steps": window_reached["train_window_reached_env_steps"],
            "wall_s": window_reached["wall_s"]},
        "wall_s": wall_s,
        # This process's compile (on --resume: the chunk programs only, init is not run again)
        "compile": compile_summary,
    }


def check_chunk_finite(agent_state: Any, sums: dict, chunk: int, chunk_env_steps: int,
                       rows: list[dict]) -> NonFiniteError | None:
    """The error to stop with when chunk `chunk`'s loss, params or optimiser state are not all
    finite (`finite_flags`), else None; `rows` are the finished chunks' metrics."""
    bad = non_finite(jax.device_get(_finite_flags(agent_state, sums["loss_sum"])))
    if not bad:
        return None
    kept = (f"kept {CHECKPOINT_FILE} and {POLICY_FILE} of chunk {rows[-1]['chunk']}" if rows
            else "no chunk finished, nothing kept")
    return NonFiniteError(f"non-finite {' and '.join(bad)} in chunk {chunk} (env steps {chunk * chunk_env_steps}-"
                          f"{(chunk + 1) * chunk_env_steps}): the run diverged; {kept}. Lower agent.lr or "
                          f"set agent.max_grad_norm")


def load_policy(run_dir: str | Path) -> tuple[Config, Trainer, Any]:
    """Config, trainer and agent state (params from policy.npz) of a run or results directory."""
    rd = RunDir(run_dir)
    cfg = rd.load_config()
    trainer, _ = build(cfg)
    params = checkpoint.load(rd.policy_file, policy_template(trainer))
    if not all_finite(params):
        raise NonFiniteError(f"{str(rd.policy_file)!r} holds non-finite params (NaN or inf): the run "
                             "diverged; nothing to evaluate or export")
    # One program, not one dispatch per op: the networks' draws are what the params replace.
    agent_state = jax.jit(trainer.agent.init)(jax.random.key(0))
    return cfg, trainer, dataclasses.replace(agent_state, **{trainer.agent.policy_field: params})


def evaluate(run_dir: str | Path, episodes: int | None = None, seed: int | None = None) -> dict:
    """Greedy success over `episodes` episodes, consecutive in each of the config's `eval.envs` envs
    (state carried over), at a seed other than training's."""
    if seed is not None and abs(seed) > config.SEED_MAX:
        raise ConfigError(f"--seed = {seed}: must be at most {config.SEED_MAX} in magnitude (a 64-bit seed)")
    cfg, trainer, agent_state = load_policy(run_dir)
    episodes = cfg.eval.episodes if episodes is None else episodes
    envs = cfg.eval.envs
    if episodes % envs:
        raise ConfigError(f"episodes = {episodes}: must be a multiple of eval.envs ({envs})")
    most = config.INT32_MAX // trainer.env.spec.max_steps * envs
    if episodes > most:
        raise ConfigError(f"episodes = {episodes}: must be at most {most} (the roll-out counts its "
                          f"{trainer.env.spec.max_steps}-step episodes in int32)")
    seed = cfg.train.seed + cfg.eval.seed_offset if seed is None else seed
    if seed == cfg.train.seed:
        raise ConfigError(f"eval seed {seed} equals the training seed; pick another")
    run_eval = jax.jit(make_evaluate(trainer.env, trainer.greedy_policy, envs, episodes // envs))
    result = jax.device_get(run_eval(agent_state, jax.random.key(seed)))
    out = {"env": cfg.env.name, "seed": seed, **{k: float(v) for k, v in result.as_dict().items()}}
    criterion = find_hook(trainer.env, "success_criterion")  # optional: "at 2 cm"
    if criterion is not None:
        out["success_criterion"] = criterion
    return out
