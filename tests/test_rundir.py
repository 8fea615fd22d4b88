"""`rundir.RunDir`: where a run directory's files live, and how each is written and read back,
without training anything (the runs themselves: tests/test_cli.py, test_faults.py)."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from jaxrl_robots import checkpoint, config, run, rundir
from jaxrl_robots.checkpoint import CheckpointError
from jaxrl_robots.config import ConfigError
from jaxrl_robots.rundir import RunDir


def rows(n: int) -> list[dict]:
    return [{"chunk": k, "env_steps": 100.0 * (k + 1), "eval_success_rate": k / 10} for k in range(n)]


def test_paths_are_the_named_files_in_the_folder(tmp_path):
    rd = RunDir(str(tmp_path / "run"))
    base = tmp_path / "run"
    assert rd.path == base
    assert (rd.config_file, rd.checkpoint_file, rd.policy_file, rd.metrics_file, rd.summary_file, rd.curve_file) == (
        base / "config.toml", base / "checkpoint.npz", base / "policy.npz", base / "metrics.jsonl",
        base / "summary.json", base / "learning_curve.png")
    assert rd.history_file(7) == base / "policies" / "chunk_0007.npz" == rundir.history_file(base, 7)


def test_run_re_exports_the_same_names():
    for name in ("CONFIG_FILE", "CHECKPOINT_FILE", "POLICY_FILE", "HISTORY_DIR", "METRICS_FILE", "SUMMARY_FILE",
                 "CURVE_FILE", "RunLock", "BackgroundWriter", "dump_toml", "load_run_config", "write_text",
                 "read_metrics", "append_metrics", "save_history", "history_file"):
        assert getattr(run, name) is getattr(rundir, name)


def test_appended_metrics_read_back_in_order(tmp_path):
    rd = RunDir(tmp_path)
    assert rd.read_metrics() == [] == run.read_metrics(tmp_path)  # no file yet
    for row in rows(4):
        rd.append_metrics(row)
    assert rd.read_metrics() == rows(4) == run.read_metrics(tmp_path)
    assert rd.read_metrics(2) == rows(2)
    assert rd.metrics_file.read_text().splitlines()[1] == json.dumps(rows(4)[1])


def test_write_metrics_replaces_the_file(tmp_path):
    rd = RunDir(tmp_path)
    for row in rows(4):
        rd.append_metrics(row)
    rd.write_metrics(rows(2))
    assert rd.read_metrics() == rows(2)
    assert not list(tmp_path.glob("*.tmp"))


def test_a_torn_last_line_is_dropped_and_a_bad_earlier_one_refused(tmp_path):
    rd = RunDir(tmp_path)
    good = "".join(json.dumps(r) + "\n" for r in rows(2))
    rd.metrics_file.write_text(good + '{"chunk": 2, "env_st')
    assert rd.read_metrics() == rows(2)
    rd.metrics_file.write_text("{broken\n" + good)
    with pytest.raises(CheckpointError, match="line 1 is not a metrics row"):
        rd.read_metrics()


def test_summary_is_written_atomically(tmp_path, monkeypatch):
    rd = RunDir(tmp_path)
    rd.write_summary({"env": "cartpole", "wall_s": 1.5})
    assert rd.summary_file.read_text() == json.dumps({"env": "cartpole", "wall_s": 1.5}, indent=2) + "\n"

    def die(*_):
        raise OSError("killed before the rename")

    monkeypatch.setattr(rundir.os, "replace", die)
    with pytest.raises(OSError, match="killed"):
        rd.write_summary({"env": "other"})
    monkeypatch.undo()
    assert json.loads(rd.summary_file.read_text()) == {"env": "cartpole", "wall_s": 1.5}  # the old one, whole
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]  # no .tmp left


def test_a_new_run_needs_a_free_path_and_writes_its_config(tmp_path):
    cfg = config.Config()
    rd = RunDir(tmp_path / "a" / "run")
    rd.check_new()  # absent
    rd.create(cfg)
    assert rd.load_config() == cfg == run.load_run_config(rd.path)
    with pytest.raises(ConfigError, match="exists and is not empty"):
        rd.check_new()
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "config.toml.tmp").write_text("")  # a kill before config.toml landed
    RunDir(tmp_path / "b").check_new()
    (tmp_path / "c").write_text("")
    with pytest.raises(ConfigError, match="exists and is not empty"):
        RunDir(tmp_path / "c").check_new()
    with pytest.raises(ConfigError, match="is not a run directory"):
        RunDir(tmp_path / "b").load_config()


def test_the_lock_is_exclusive_until_closed(tmp_path):
    rd = RunDir(tmp_path)
    lock = rd.lock()
    with pytest.raises(ConfigError, match="in use by another"):
        rd.lock()
    lock.close()
    rd.lock().close()


def test_a_directory_starts_afresh_until_a_checkpoint_or_a_second_row(tmp_path):
    rd = RunDir(tmp_path)
    assert rd.starts_afresh()
    rd.append_metrics(rows(1)[0])  # chunk 0's row may land before its checkpoint
    assert rd.starts_afresh()
    rd.append_metrics(rows(2)[1])
    assert not rd.starts_afresh()
    rd.write_metrics([])
    checkpoint.save(rd.checkpoint_file, {"w": np.zeros(2, np.float32)}, meta={"chunk": 0, "wall_s": 2.0})
    assert not rd.starts_afresh()


def test_chunk_files_and_history_round_trip(tmp_path):
    rd = RunDir(tmp_path)
    state = {"w": np.arange(3, dtype=np.float32)}
    policy = {"q": np.ones((2, 2), np.float32)}
    rd.write_chunk(state, policy, 4, 9.5, {"env": "cartpole"}, {"env": "cartpole", "chunk": 4})
    loaded, wall = rd.load_checkpoint(state)
    np.testing.assert_array_equal(loaded["w"], state["w"])
    assert wall == 9.5 and checkpoint.read_meta(rd.checkpoint_file)["chunk"] == 4
    assert checkpoint.read_meta(rd.policy_file)["chunk"] == 4
    assert rd.history_files() == [rd.history_file(4)]
    rd.write_chunk(state, policy, 5, 10.0, None, None)  # neither history nor a policy to keep
    assert rd.history_files() == [rd.history_file(4)]
    assert checkpoint.read_meta(rd.policy_file)["chunk"] == 4

    history = {"q": np.stack([np.full((2, 2), k, np.float32) for k in range(3)])}  # (num_chunks, 2, 2)
    other = RunDir(tmp_path / "member")
    other.path.mkdir()
    run.save_history(other.path, history, {"env": "cartpole"})
    assert other.history_files() == [other.history_file(k) for k in range(3)]
    for k, path in enumerate(other.history_files()):
        np.testing.assert_array_equal(checkpoint.load(path, policy)["q"], history["q"][k])
        assert checkpoint.read_meta(path) == {"env": "cartpole", "chunk": k}


def test_remove_deletes_the_folder(tmp_path):
    rd = RunDir(tmp_path / "run")
    rd.create(config.Config())
    rd.remove()
    assert not rd.path.exists()
    assert os.listdir(tmp_path) == []
