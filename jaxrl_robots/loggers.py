"""Where a run's per-chunk rows go besides metrics.jsonl: TensorBoard event files, Weights & Biases.

`make_loggers(names, run_dir, run_name, config)` returns one logger per name; each has
`log(row)` (one chunk's row, the dict appended to metrics.jsonl: its numeric values are logged
under the same keys, at step = the row's `env_steps`) and `close()`. The runner calls them on the
host between chunks, never inside the compiled program.

    "jsonl"        metrics.jsonl itself, which the runner always writes: no extra logger
    "tensorboard"  event files in RUN_DIR/tensorboard/ via tensorboardX, which writes them without
                   TensorFlow (already installed as a brax dependency); read them with TensorBoard
                   or `read_tensorboard`
    "wandb"        a W&B run with the config, if `wandb` is installed; offline (files under
                   RUN_DIR/wandb, sync later with `wandb sync`) unless WANDB_MODE says otherwise
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from jaxrl_robots.config import ConfigError

NAMES = ("jsonl", "tensorboard", "wandb")
TENSORBOARD_DIR = "tensorboard"
STEP_KEY = "env_steps"


def numeric(row: dict) -> dict[str, float]:
    """The row's finite-or-not numbers (bools and None left out), as floats."""
    return {k: float(v) for k, v in row.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}


class TensorBoardLogger:
    """Scalars of each row at step `env_steps` in RUN_DIR/tensorboard/ (tensorboardX)."""

    def __init__(self, run_dir: Path):
        try:
            from tensorboardX import SummaryWriter
        except ImportError:
            raise ConfigError("--log tensorboard needs tensorboardX; pip install -e '.[log]'") from None
        self.writer = SummaryWriter(logdir=str(run_dir / TENSORBOARD_DIR))

    def log(self, row: dict) -> None:
        values = numeric(row)
        step = int(values.get(STEP_KEY, values.get("chunk", 0)))
        for key, value in values.items():
            self.writer.add_scalar(key, value, global_step=step)
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()


class WandbLogger:
    """Each row as one `wandb.log` call at step `env_steps`; offline unless WANDB_MODE is set."""

    def __init__(self, run_dir: Path, run_name: str, config: dict):
        try:
            import wandb
        except ImportError:
            raise ConfigError("--log wandb needs wandb; pip install wandb") from None
        self.wandb = wandb
        mode = os.environ.get("WANDB_MODE", "offline")
        self.run = wandb.init(project=os.environ.get("WANDB_PROJECT", "jaxrl-robots"), name=run_name,
                              dir=str(run_dir), config=config, mode=mode, reinit=True)

    def log(self, row: dict) -> None:
        values = numeric(row)
        self.run.log(values, step=int(values.get(STEP_KEY, values.get("chunk", 0))))

    def close(self) -> None:
        self.run.finish()


def check(names: Sequence[str]) -> None:
    """Refuse, with a one-line `ConfigError`, names that are unknown or whose library is missing;
    the runner asks before it makes the run directory."""
    for name in names:
        if name not in NAMES:
            raise ConfigError(f"--log {name!r}: must be one of {', '.join(NAMES)}")
        module, hint = {"tensorboard": ("tensorboardX", "pip install -e '.[log]'"),
                        "wandb": ("wandb", "pip install wandb")}.get(name, (None, None))
        if module is not None:
            try:
                __import__(module)
            except ImportError:
                raise ConfigError(f"--log {name} needs {module}; {hint}") from None


def make_loggers(names: Sequence[str], run_dir: str | Path, run_name: str, config: dict | None = None) -> list[Any]:
    """One logger per name of `NAMES` ("jsonl" needs none: the runner writes metrics.jsonl)."""
    out: list[Any] = []
    for name in dict.fromkeys(names):
        if name not in NAMES:
            raise ConfigError(f"--log {name!r}: must be one of {', '.join(NAMES)}")
        if name == "tensorboard":
            out.append(TensorBoardLogger(Path(run_dir)))
        elif name == "wandb":
            out.append(WandbLogger(Path(run_dir), run_name, config or {}))
    return out


def read_tensorboard(log_dir: str | Path) -> dict[str, list[tuple[int, float]]]:
    """Every scalar of the event files under `log_dir`: tag -> [(step, value), ...] in file order.

    Reads the TFRecord framing directly (length, its CRC, the event, its CRC) and parses each
    event with tensorboardX's protobuf classes, so no TensorFlow or TensorBoard is needed.
    """
    import struct

    from tensorboardX.proto import event_pb2

    out: dict[str, list[tuple[int, float]]] = {}
    for path in sorted(Path(log_dir).rglob("events.out.tfevents.*")):
        data = path.read_bytes()
        offset = 0
        while offset + 12 <= len(data):
            (length,) = struct.unpack_from("<Q", data, offset)
            start = offset + 12
            event = event_pb2.Event.FromString(data[start:start + length])
            offset = start + length + 4
            for value in event.summary.value:
                number = value.simple_value if value.HasField("simple_value") else math.nan
                out.setdefault(value.tag, []).append((int(event.step), float(number)))
    return out
