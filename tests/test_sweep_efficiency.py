"""bench/sweep_efficiency.py: the records of a tiny CartPole sweep at K = 1, 2, merged into a results file."""

from __future__ import annotations

import json
from pathlib import Path

import jax
import pytest

from bench import sweep_efficiency

CONFIG = Path(__file__).resolve().parent.parent / "experiments" / "cartpole_dqn.toml"


def test_efficiency_is_k_times_single_over_k_members():
    records = [{"num_members": 1, "best_s": 2.0}, {"num_members": 8, "best_s": 4.0}]
    assert [r["efficiency"] for r in sweep_efficiency.with_efficiency(records)] == [1.0, 4.0]
    assert sweep_efficiency.with_efficiency([{"num_members": 8, "best_s": 4.0}])[0]["efficiency"] is None


@pytest.fixture(scope="module")
def merged(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "cpu-2026-12-15.json"
    out.write_text(json.dumps({"env_throughput": {"panda": {"records": []}}}))
    sweep_efficiency.main(["--config", str(CONFIG), "--ks", "2,1", "--env-steps", "1024",
                           "--repeats", "1", "--set", "train.eval_envs=8", "--out", str(out)])
    return json.loads(out.read_text())


def test_merge_keeps_the_other_keys(merged):
    assert merged["env_throughput"] == {"panda": {"records": []}}
    assert list(merged["sweep_efficiency"]) == ["cartpole_dqn"]


def test_records_per_k_are_consistent(merged):
    entry = merged["sweep_efficiency"]["cartpole_dqn"]
    records = entry["records"]
    assert [r["num_members"] for r in records] == [1, 2]
    for r in records:
        assert r["compile_s"] > 0 and r["best_s"] > 0
        assert r["s_per_member"] == pytest.approx(r["best_s"] / r["num_members"])
        assert r["env_steps_per_s"] == pytest.approx(r["num_members"] * 1024 / r["best_s"])
    assert records[0]["efficiency"] == 1.0
    assert records[1]["efficiency"] == pytest.approx(2 * records[0]["best_s"] / records[1]["best_s"])


def test_settings_come_from_the_config(merged):
    entry = merged["sweep_efficiency"]["cartpole_dqn"]
    # cartpole_dqn.toml: 8 envs, 128 updates of 64 every 32 iterations (256 env steps); the chunk
    # (2048) shrinks to the 1024 env steps per member.
    assert entry["settings"] | {"hidden": None} == {
        "env": "cartpole", "algo": "dqn", "num_envs": 8, "env_steps_per_member": 1024, "chunk_env_steps": 1024,
        "updates_per_env_step": 0.5, "batch_size": 64, "replay": "uniform", "capacity": 100_000, "hidden": None,
        "eval_envs": 8}
    assert entry["header"]["device"] == jax.devices()[0].device_kind and entry["overrides"] == ["train.eval_envs=8"]
