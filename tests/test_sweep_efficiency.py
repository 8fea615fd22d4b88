"""bench/sweep_efficiency.py: the records of a tiny CartPole sweep at K = 1, 2, written as one results record."""

from __future__ import annotations

import json
from pathlib import Path

import jax
import pytest

from bench import record, sweep_efficiency

CONFIG = Path(__file__).resolve().parent.parent / "experiments" / "cartpole_dqn.toml"


def test_efficiency_is_k_times_single_over_k_members():
    records = [{"num_members": 1, "best_s": 2.0}, {"num_members": 8, "best_s": 4.0}]
    assert [r["efficiency"] for r in sweep_efficiency.with_efficiency(records)] == [1.0, 4.0]
    assert sweep_efficiency.with_efficiency([{"num_members": 8, "best_s": 4.0}])[0]["efficiency"] is None


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    other = record.write_record(record.make_record("floor", "floor", {"envs": {}}, device="cpu", command="c"), out)
    returned = sweep_efficiency.main(["--config", str(CONFIG), "--ks", "2,1", "--env-steps", "1024",
                                      "--repeats", "1", "--set", "train.eval_envs=8", "--out", str(out)])
    path = out / f"sweep_efficiency_cartpole_dqn_{record.device_class(jax.devices()[0].device_kind)}.json"
    data = json.loads(path.read_text())
    assert record.validate(data, path.name) == []
    assert data["data"] == json.loads(json.dumps(returned))
    assert sorted(p.name for p in out.iterdir()) == sorted([other.name, path.name])  # the other study stays
    return data


def test_the_record_names_its_study_device_and_command(written):
    assert (written["study"], written["kind"]) == ("sweep_efficiency_cartpole_dqn", "sweep_efficiency")
    assert written["device"] == jax.devices()[0].device_kind and written["commit"]
    assert written["command"].startswith("python -m bench.sweep_efficiency --config ")


def test_records_per_k_are_consistent(written):
    entry = written["data"]
    records = entry["records"]
    assert [r["num_members"] for r in records] == [1, 2]
    for r in records:
        assert r["compile_s"] > 0 and r["best_s"] > 0
        assert r["s_per_member"] == pytest.approx(r["best_s"] / r["num_members"])
        assert r["env_steps_per_s"] == pytest.approx(r["num_members"] * 1024 / r["best_s"])
    assert records[0]["efficiency"] == 1.0
    assert records[1]["efficiency"] == pytest.approx(2 * records[0]["best_s"] / records[1]["best_s"])


def test_settings_come_from_the_config(written):
    entry = written["data"]
    # cartpole_dqn.toml: 8 envs, 128 updates of 64 every 32 iterations (256 env steps); the chunk
    # (2048) shrinks to the 1024 env steps per member.
    assert entry["settings"] | {"hidden": None} == {
        "env": "cartpole", "algo": "dqn", "num_envs": 8, "env_steps_per_member": 1024, "chunk_env_steps": 1024,
        "updates_per_env_step": 0.5, "batch_size": 64, "replay": "uniform", "capacity": 100_000, "hidden": None,
        "eval_envs": 8}
    assert entry["overrides"] == ["train.eval_envs=8"] and entry["repeats"] == 1
