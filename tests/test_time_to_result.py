"""bench/time_to_result.py end to end on a tiny cartpole config: one seed, a fresh `jaxrl-robots
train` process and its `eval`, and the record the bench writes from their files."""

from __future__ import annotations

import json
import os
from pathlib import Path

from bench import record, time_to_result

from helpers import TINY_CARTPOLE_TOML

REPO = Path(__file__).resolve().parent.parent
# The criterion is met at the first check: every greedy cartpole episode returns at least 1.
TINY_TOML = TINY_CARTPOLE_TOML + "stop_return = 1.0\n\n[eval]\nepisodes = 2\n"


def test_one_seed_is_timed_from_its_own_process(tmp_path, monkeypatch):
    config = tmp_path / "tiny.toml"
    config.write_text(TINY_TOML)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    result = time_to_result.main([str(config), "--out", str(tmp_path / "out"), "--seeds", "3",
                                  "--results", str(tmp_path / "results"), "--note", "tiny"])
    path = tmp_path / "results" / "time_to_result_tiny_cpu.json"
    assert json.loads(path.read_text()) == result and record.validate(result, path.name) == []
    assert (result["study"], result["kind"], result["note"]) == ("time_to_result_tiny", "time_to_result", "tiny")
    assert result["command"].startswith("python -m bench.time_to_result ") and result["commit"]
    assert (result["data"]["config"], result["data"]["overrides"]) == (str(config), [])
    (run,) = result["data"]["runs"]
    assert run["seed"] == 3 and run["reached"]
    assert run["env_steps"] == 400  # stopped after the first chunk, as the criterion was met there
    rows = [json.loads(line) for line in (tmp_path / "out" / "seed3" / "metrics.jsonl").read_text().splitlines()]
    assert run["first_check_wall_s"] == rows[0]["wall_s"] == run["in_run_time_to_target_s"]
    assert run["chunks"] == [{k: row[k] for k in time_to_result.CHUNK_KEYS} for row in rows]
    assert 0 < run["in_run_time_to_target_s"] < run["command_wall_s"]  # imports and writes come on top
    assert run["eval"]["episodes"] == 2 and run["eval"]["seed"] != 3
    assert (result["device"], result["device_class"]) == ("cpu", "cpu")


def test_a_config_without_a_stop_criterion_is_a_full_run_study(tmp_path):
    config = tmp_path / "tiny.toml"
    config.write_text(TINY_CARTPOLE_TOML)
    assert time_to_result.default_study(str(config), []) == "full_run_tiny"
    assert time_to_result.default_study(str(config), ["train.stop_success=0.5"]) == "time_to_result_tiny"
