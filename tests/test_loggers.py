"""`jaxrl-robots train --log tensorboard`: TensorBoard event files beside metrics.jsonl holding the
same values at the same env steps, read back by tensorboardX's protobufs (`loggers.read_tensorboard`)
and, where installed, by TensorBoard's own EventAccumulator."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from jaxrl_robots import loggers

from helpers import TINY_CARTPOLE_TOML, assert_one_line_error, call

pytest.importorskip("tensorboardX", reason="the log extra: pip install -e '.[log]'")


def metrics_rows(run_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def logged_run(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("logged")
    config_path = root / "cartpole.toml"
    config_path.write_text(TINY_CARTPOLE_TOML)
    run_dir = root / "run"
    result = call("train", str(config_path), "--out", str(run_dir), "--no-progress", "--log", "tensorboard")
    assert result.rc == 0, result.stderr
    return run_dir


def test_tensorboard_events_hold_the_metrics_rows(logged_run):
    rows = metrics_rows(logged_run)
    assert len(rows) == 2
    assert list((logged_run / loggers.TENSORBOARD_DIR).glob("events.out.tfevents.*"))
    scalars = loggers.read_tensorboard(logged_run / loggers.TENSORBOARD_DIR)
    numeric_keys = {k for row in rows for k, v in row.items() if isinstance(v, (int, float))}
    assert set(scalars) == numeric_keys
    for key in numeric_keys:
        steps = [s for s, _ in scalars[key]]
        values = np.asarray([v for _, v in scalars[key]])
        assert steps == [int(r["env_steps"]) for r in rows], key
        # Event files store scalars as float32.
        np.testing.assert_array_equal(values, np.float32([r[key] for r in rows]), err_msg=key)


def test_tensorboards_own_reader_agrees(logged_run):
    accumulator_module = pytest.importorskip("tensorboard.backend.event_processing.event_accumulator")
    accumulator = accumulator_module.EventAccumulator(str(logged_run / loggers.TENSORBOARD_DIR))
    accumulator.Reload()
    rows = metrics_rows(logged_run)
    for key in ("eval_success_rate", "eval_mean_return", "loss", "wall_s", "train_mean_return"):
        events = accumulator.Scalars(key)
        assert [e.step for e in events] == [int(r["env_steps"]) for r in rows]
        np.testing.assert_array_equal([e.value for e in events], np.float32([r[key] for r in rows]))


def test_log_refuses_a_missing_library_before_any_file(tmp_path, monkeypatch):
    config_path = tmp_path / "cartpole.toml"
    config_path.write_text(TINY_CARTPOLE_TOML)
    monkeypatch.setitem(sys.modules, "wandb", None)
    run_dir = tmp_path / "run"
    result = call("train", str(config_path), "--out", str(run_dir), "--no-progress", "--log", "wandb")
    assert_one_line_error(result, "wandb")
    assert not run_dir.exists()
    monkeypatch.setitem(sys.modules, "tensorboardX", None)
    assert_one_line_error(call("train", str(config_path), "--out", str(run_dir), "--no-progress", "--log",
                               "tensorboard"), "pip install -e '.[log]'")
    assert not run_dir.exists()


def test_numeric_keeps_numbers_only():
    assert loggers.numeric({"a": 1, "b": 2.5, "c": True, "d": None, "e": "x"}) == {"a": 1.0, "b": 2.5}


def test_wandb_offline_run_records_the_rows(tmp_path, monkeypatch):
    """Offline W&B (no network): the run file holds each logged key and value. wandb's own reader of
    that file is internal, so the test looks for the rows' JSON values in its protobuf records."""
    pytest.importorskip("wandb")
    monkeypatch.delenv("WANDB_MODE", raising=False)
    monkeypatch.setenv("WANDB_SILENT", "true")
    (logger,) = loggers.make_loggers(["wandb", "jsonl"], tmp_path, "test-run", {"train": {"seed": 3}})
    rows = [{"chunk": 0, "env_steps": 400.0, "eval_mean_return": 12.34567}, {"chunk": 1, "env_steps": 800.0,
                                                                            "eval_mean_return": -7.654321}]
    for row in rows:
        logger.log(row)
    logger.close()
    (run_file,) = tmp_path.glob("wandb/offline-run-*/run-*.wandb")
    data = run_file.read_bytes()
    assert b"eval_mean_return" in data
    for row in rows:
        assert json.dumps(row["eval_mean_return"]).encode() in data
