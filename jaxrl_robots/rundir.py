"""A run directory: where each of its files lives, and how each is written and read back.

A run directory holds:
    config.toml         the resolved config (what `--resume` and `eval` rebuild the run from)
    metrics.jsonl       one JSON object per chunk (env steps, episodes, success rates, loss, wall time;
                        `iterations_s` of a chunk's `chunk_s` is its training, the rest its greedy check)
    checkpoint.npz      the whole TrainState after the last finished chunk (atomic)
    policy.npz          the greedy policy's params only (DQN: Q-net, DDPG: actor); what results/ commits, `eval` reads.
                        The last chunk's, or with `train.keep_best` the best chunk's by its greedy check
                        (success rate, ties broken by mean return; the earlier chunk on a full tie)
    policies/           with `train.policy_history`: chunk_K.npz, the greedy policy after chunk K (each chunk)
    learning_curve.png  success rate vs training episodes
    summary.json        final numbers, wall times, time to the stop criterion, and `compile`: each program's
                        lower and compile seconds and whether it came from the persistent compilation cache

`RunDir` names these files and reads and writes them; `run.train` decides what goes in them and
when. config.toml, summary.json, the checkpoint and the policies are replaced atomically (text
by `write_text`, arrays by `checkpoint.save`): a kill leaves the old file or the new.
metrics.jsonl grows by one appended line per chunk (a kill mid-append leaves a torn last line,
which reading it drops); the figure is drawn when a process's chunk loop ends.
`BackgroundWriter` writes a chunk's checkpoint and policies while the next chunk computes. The
process training in a directory holds an exclusive `flock` on it (`RunLock`).
"""

from __future__ import annotations

import concurrent.futures
import fcntl
import json
import math
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax

from jaxrl_robots import checkpoint, config
from jaxrl_robots.checkpoint import CheckpointError
from jaxrl_robots.config import Config, ConfigError

CONFIG_FILE = "config.toml"
CHECKPOINT_FILE = "checkpoint.npz"
POLICY_FILE = "policy.npz"
HISTORY_DIR = "policies"
METRICS_FILE = "metrics.jsonl"
SUMMARY_FILE = "summary.json"
CURVE_FILE = "learning_curve.png"


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        # JSON escapes are TOML escapes, except that JSON's surrogate pairs for non-BMP characters
        # are invalid TOML (so keep those literal) and TOML also forbids a raw DEL.
        return json.dumps(value, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} to TOML")


def dump_toml(cfg: Config) -> str:
    """The config as TOML text that `config.load` reads back to an equal config."""
    lines = []
    for section, values in config.to_dict(cfg).items():
        tables = {name: values.pop(name.split(".")[1]) for name in config.ENV_TABLES if section == "env"}
        lines.append(f"[{section}]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in values.items()]
        for name, params in tables.items():
            if not params and name != "env.params":  # an empty check table is the default: left out
                continue
            lines.append(f"\n[{name}]")
            lines += [f"{k} = {_toml_value(v)}" for k, v in params.items()]
        lines.append("")
    return "\n".join(lines)


def load_run_config(run_dir: str | Path) -> Config:
    """The config in a run directory's config.toml; ConfigError where there is none."""
    path = Path(run_dir) / CONFIG_FILE
    if not path.is_file():
        raise ConfigError(f"{str(run_dir)!r} is not a run directory (no {CONFIG_FILE})")
    return config.load(path)


def write_text(path: Path, text: str) -> None:
    """Write a small text file atomically (a temporary file, fsynced, renamed, the folder fsynced):
    a kill or a power cut leaves the old or the new."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        checkpoint.fsync_dir(path.parent)
    finally:
        tmp.unlink(missing_ok=True)


def read_metrics_file(path: Path, upto_chunk: float = math.inf) -> list[dict]:
    """The rows of a metrics.jsonl before `upto_chunk`. A torn last line (a kill mid-append) is
    dropped; a bad line before it is a `CheckpointError`."""
    if not path.is_file():
        return []
    lines = [line for line in path.read_text(encoding="utf-8", errors="replace").splitlines() if line.strip()]
    rows = []
    for i, line in enumerate(lines):
        try:
            row = json.loads(line)
            rows.append(row if isinstance(row, dict) and "chunk" in row else None)
        except json.JSONDecodeError:
            rows.append(None)
        if rows[-1] is None:
            if i == len(lines) - 1:
                rows.pop()
            else:
                raise CheckpointError(f"{str(path)!r} is corrupt: line {i + 1} is not a metrics row")
    return [r for r in rows if r["chunk"] < upto_chunk]


def read_metrics(run_dir: str | Path) -> list[dict]:
    """Every row of a run directory's metrics.jsonl, one per finished chunk ([] before the first)."""
    return RunDir(run_dir).read_metrics()


def append_metrics(path: Path, row: dict) -> None:
    """One chunk's row at the end of a metrics.jsonl."""
    with open(path, "a", encoding="utf-8") as f:
        f.write(json.dumps(row) + "\n")
        f.flush()
        os.fsync(f.fileno())


def history_file(run_dir: str | Path, chunk: int) -> Path:
    """Where `train.policy_history` keeps the policy after `chunk`."""
    return RunDir(run_dir).history_file(chunk)


def save_history(run_dir: str | Path, history: Any, meta: dict) -> None:
    """Every chunk's policy of one run, leaves (num_chunks, ...), as policies/chunk_K.npz."""
    RunDir(run_dir).save_history(history, meta)


class RunLock:
    """An exclusive `flock` on the run directory itself (no lock file to leave behind), held until
    `close`; ConfigError at once if another process holds it."""

    def __init__(self, run_dir: Path):
        self._fd = os.open(run_dir, os.O_RDONLY)
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(self._fd)
            raise ConfigError(f"run directory {str(run_dir)!r} is in use by another jaxrl-robots process; "
                              "wait for it to finish or stop it") from None

    def close(self) -> None:
        os.close(self._fd)  # releases the lock


class BackgroundWriter:
    """Runs one chunk's file writes (checkpoint, policies) on a background thread while the next
    chunk computes: on a GPU a short chunk's writes can take about as long as its program.
    `submit` first waits for the previous chunk's writes, so at most one chunk's are in flight and
    they land in order; `wait` and `close` re-raise what a write raised. The arrays written are the
    chunk's own (jax arrays are immutable and the programs donate none), so the next chunk cannot
    change them mid-write."""

    def __init__(self):
        self._pool = concurrent.futures.ThreadPoolExecutor(1)
        self._pending: concurrent.futures.Future | None = None

    def submit(self, write: Callable[[], None]) -> None:
        self.wait()
        self._pending = self._pool.submit(write)

    def wait(self) -> None:
        pending, self._pending = self._pending, None
        if pending is not None:
            pending.result()

    def close(self) -> None:
        try:
            self.wait()
        finally:
            self._pool.shutdown()


class RunDir:
    """The files of the run directory at `path` (which need not exist yet)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.config_file = self.path / CONFIG_FILE
        self.checkpoint_file = self.path / CHECKPOINT_FILE
        self.policy_file = self.path / POLICY_FILE
        self.history_dir = self.path / HISTORY_DIR
        self.metrics_file = self.path / METRICS_FILE
        self.summary_file = self.path / SUMMARY_FILE
        self.curve_file = self.path / CURVE_FILE

    def __repr__(self) -> str:
        return f"RunDir({str(self.path)!r})"

    # ---- the directory -------------------------------------------------------------------------

    def check_new(self) -> None:
        """ConfigError unless the path is free for a new run: absent, or a folder holding only
        temporary files (one a kill left before its config.toml landed)."""
        if self.path.exists() and (not self.path.is_dir() or any(not p.name.endswith(".tmp")
                                                                 for p in self.path.iterdir())):
            raise ConfigError(f"run directory {str(self.path)!r} exists and is not empty; "
                              "use --resume or another --out")

    def create(self, cfg: Config) -> None:
        """Make the folder (and its parents) and write `cfg` to config.toml."""
        self.path.mkdir(parents=True, exist_ok=True)
        write_text(self.config_file, dump_toml(cfg))

    def lock(self) -> RunLock:
        """The directory's exclusive lock (`RunLock`), held until its `close`."""
        return RunLock(self.path)

    def remove(self) -> None:
        """Delete the directory and everything in it (what of it can be deleted)."""
        shutil.rmtree(self.path, ignore_errors=True)

    def load_config(self) -> Config:
        return load_run_config(self.path)

    # ---- checkpoint and policies ---------------------------------------------------------------

    def has_checkpoint(self) -> bool:
        return self.checkpoint_file.exists()

    def starts_afresh(self) -> bool:
        """Whether no chunk's checkpoint ever reached the directory (killed during its first chunk):
        no checkpoint, and no metrics row past chunk 0's (which may land before its checkpoint).
        `--resume` starts such a directory from the beginning."""
        return not self.has_checkpoint() and not self.read_metrics()[1:]

    def load_checkpoint(self, template: Any) -> tuple[Any, float]:
        """The TrainState in checkpoint.npz (laid out as `template`) and the run's wall seconds up to it."""
        state = checkpoint.load(self.checkpoint_file, template)
        return state, checkpoint.read_meta(self.checkpoint_file).get("wall_s", 0.0)

    def write_chunk(self, state: Any, policy: Any, chunk: int, wall: float, history_meta: dict | None,
                    policy_meta: dict | None) -> None:
        """A finished chunk's files: checkpoint.npz (meta: `chunk`, `wall` seconds); with
        `history_meta`, policies/chunk_K.npz; with `policy_meta` (the chunk's policy is the one to
        keep), policy.npz."""
        checkpoint.save(self.checkpoint_file, state, meta={"chunk": chunk, "wall_s": wall})
        if history_meta is not None:
            self.save_chunk_policy(chunk, policy, history_meta)
        if policy_meta is not None:
            checkpoint.save(self.policy_file, policy, meta=policy_meta)

    def history_file(self, chunk: int) -> Path:
        """Where `train.policy_history` keeps the policy after `chunk`."""
        return self.history_dir / f"chunk_{chunk:04d}.npz"

    def history_files(self) -> list[Path]:
        """Every policies/chunk_K.npz, in chunk order."""
        return sorted(self.history_dir.glob("chunk_*.npz"))

    def save_chunk_policy(self, chunk: int, params: Any, meta: dict) -> None:
        """policies/chunk_K.npz: the policy params after `chunk` (`train.policy_history`)."""
        path = self.history_file(chunk)
        path.parent.mkdir(exist_ok=True)
        checkpoint.save(path, params, meta={**meta, "chunk": chunk})

    def save_history(self, history: Any, meta: dict) -> None:
        """Every chunk's policy of one run, leaves (num_chunks, ...), as policies/chunk_K.npz."""
        for chunk in range(jax.tree.leaves(history)[0].shape[0]):
            self.save_chunk_policy(chunk, jax.tree.map(lambda x: x[chunk], history), meta)  # noqa: B023

    # ---- metrics, summary, figure --------------------------------------------------------------

    def read_metrics(self, upto_chunk: float = math.inf) -> list[dict]:
        """metrics.jsonl's rows before `upto_chunk` (`read_metrics_file`)."""
        return read_metrics_file(self.metrics_file, upto_chunk)

    def write_metrics(self, rows: list[dict]) -> None:
        """Replace metrics.jsonl (atomically) by `rows`, one line each."""
        write_text(self.metrics_file, "".join(json.dumps(r) + "\n" for r in rows))

    def append_metrics(self, row: dict) -> None:
        """One chunk's row at the end of metrics.jsonl."""
        append_metrics(self.metrics_file, row)

    def write_summary(self, summary: dict) -> None:
        """summary.json (atomically), indented."""
        write_text(self.summary_file, json.dumps(summary, indent=2) + "\n")

    def plot(self, rows: list[dict], title: str) -> None:
        """learning_curve.png of metrics rows `rows`."""
        from jaxrl_robots.plots import plot_learning_curve  # matplotlib only where a figure is drawn

        plot_learning_curve(rows, self.curve_file, title)
