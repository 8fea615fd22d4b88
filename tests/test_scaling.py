"""bench/scaling.py. The sweep mode for real: a tiny CartPole sweep on 2 forced host devices against
one device, in a subprocess (the device count is fixed when JAX starts); CartPole's step is
closed-form and per env, so the members must match. The envs mode on a stand-in for `run.train` (that a sharded
run equals the one-device run is tests/test_cli.py's): what its records make of two runs' rows."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bench import record, scaling
from jaxrl_robots import config
from jaxrl_robots.config import ConfigError

from helpers import forced_devices_env

REPO = Path(__file__).resolve().parent.parent
PANDA = REPO / "experiments" / "panda_ddqn_strict.toml"
# One chunk, learning from its middle on: what is compared is the members' results on one and two
# devices. Sweeps of several chunks over several devices are tests/test_sweep.py's.
TINY_TOML = """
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
chunk_env_steps = 800
learning_starts = 400
eval_envs = 2
eval_episodes = 1
"""
SCRIPT = """
import sys
from bench import record, scaling
toml, out = sys.argv[1], sys.argv[2]
scaling.main(["sweep", "--config", toml, "--seeds", "2", "--grid", "agent.lr=1e-3,3e-3", "--out", out])
"""


@pytest.fixture(scope="module")
def results(tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("scaling")
    toml, out = root / "tiny.toml", root / "results"
    toml.write_text(TINY_TOML, encoding="utf-8")
    other = record.write_record(record.make_record("floor", "floor", {"envs": {}}, device="cpu", command="c"), out)
    done = subprocess.run([sys.executable, "-c", SCRIPT, str(toml), str(out)], cwd=REPO, env=forced_devices_env(2),
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    path = out / "scaling_sweep_tiny_cpu.json"
    assert sorted(p.name for p in out.iterdir()) == sorted([other.name, path.name])  # the other study stays
    data = json.loads(path.read_text())
    assert record.validate(data, path.name) == []
    return data


def test_one_device_is_refused_before_any_work(tmp_path):
    out = tmp_path / "results"
    with pytest.raises(ConfigError, match="1 device"):
        scaling.main(["sweep", "--out", str(out)])
    assert not out.exists()


def test_max_abs_difference_is_over_every_leaf():
    a = {"w": np.zeros((2, 3)), "b": [np.ones(2), np.array(5.0)]}
    b = {"w": np.zeros((2, 3)), "b": [np.array([1.0, 0.75]), np.array(4.5)]}
    assert scaling.max_abs_difference(a, a) == 0.0
    assert scaling.max_abs_difference(a, b) == 0.5


def test_steady_rate_leaves_out_the_compiling_first_chunk():
    rows = [{"chunk_s": 100.0}, {"chunk_s": 2.0}, {"chunk_s": 4.0}, {"chunk_s": 1.0}]
    assert scaling.steady_rate(rows, 800) == 400.0
    assert scaling.steady_rate(rows[:1], 800) is None


def test_sharded_sweep_members_equal_the_one_device_members(results):
    assert (results["study"], results["kind"], results["device"]) == ("scaling_sweep_tiny", "scaling", "cpu")
    assert results["command"].startswith("python -m bench.scaling sweep --config ")
    entry = results["data"]
    assert (entry["what"], entry["num_devices"]) == ("sweep", 2) and entry["num_members"] == 4
    assert [r["num_devices"] for r in entry["records"]] == [1, 2]
    assert [r["num_padded"] for r in entry["records"]] == [0, 0]
    one, two = entry["records"]
    assert entry["speedup"] == pytest.approx(one["run_s"] / two["run_s"])
    assert entry["max_abs_param_difference"] <= 1e-5
    assert entry["max_abs_metric_difference"] <= 1e-5
    assert all(len(v) == 4 for v in entry["final_metrics"].values())


def fake_train(returns: dict[bool, list[float]], reached: dict[bool, float | None]):
    """A stand-in for `run.train`: writes one metrics row per chunk (chunk s 10, then 2 unsharded or
    1 sharded) with the given greedy returns, and returns the summary fields the records read."""

    def train(cfg, run_dir, progress=True):
        shard = cfg.train.shard_envs
        rows = [{"chunk": i, "chunk_s": 10.0 if i == 0 else (1.0 if shard else 2.0), "eval_success_rate": 0.5,
                 "eval_mean_return": r} for i, r in enumerate(returns[shard])]
        Path(run_dir).mkdir(parents=True)
        (Path(run_dir) / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
        return {"env_devices": 2 if shard else 1, "wall_s": 30.0, "time_to_stop_success_s": reached[shard],
                "env_steps": 800.0 * len(rows), "final_eval_success_rate": 0.5}

    return train


def test_envs_records_compare_the_chunks_both_runs_ran(monkeypatch, tmp_path):
    monkeypatch.setattr(scaling.jax, "device_count", lambda: 2)
    monkeypatch.setattr(scaling.run, "train", fake_train({False: [1.0, 2.0, 3.0], True: [1.0, 2.5]},
                                                         {False: None, True: 25.0}))
    entry = scaling.main(["envs", "--config", str(PANDA), "--out", str(tmp_path)])
    one, two = entry["records"]
    chunk = config.load(PANDA).train.chunk_env_steps
    assert (one["num_devices"], two["num_devices"]) == (1, 2) and (one["chunks"], two["chunks"]) == (3, 2)
    assert one["env_steps_per_s"] == chunk / 2 and two["env_steps_per_s"] == chunk and entry["speedup"] == 2.0
    assert entry["chunks_compared"] == 2 and entry["max_abs_check_difference"] == 0.5
    assert (one["time_to_stop_success_s"], two["time_to_stop_success_s"]) == (None, 25.0)
    saved = json.loads((tmp_path / "scaling_envs_panda_ddqn_strict_cpu.json").read_text())
    assert saved["data"]["records"] == [one, two] and saved["data"]["what"] == "envs"
    assert saved["data"]["num_devices"] == 2
