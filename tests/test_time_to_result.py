"""bench/time_to_result.py end to end on a tiny cartpole config: one seed, a fresh `jaxrl-robots
train` process and its `eval`, and the record the bench writes from their files."""

from __future__ import annotations

import json
import os
from pathlib import Path

from bench import time_to_result

from helpers import TINY_CARTPOLE_TOML

REPO = Path(__file__).resolve().parent.parent
# The criterion is met at the first check: every greedy cartpole episode returns at least 1.
TINY_TOML = TINY_CARTPOLE_TOML + "stop_return = 1.0\n\n[eval]\nepisodes = 2\n"


def test_one_seed_is_timed_from_its_own_process(tmp_path, monkeypatch):
    config = tmp_path / "tiny.toml"
    config.write_text(TINY_TOML)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    result = time_to_result.main([str(config), "--out", str(tmp_path / "out"), "--seeds", "3"])
    assert json.loads((tmp_path / "out" / "time_to_result.json").read_text()) == result
    (record,) = result["runs"]
    assert record["seed"] == 3 and record["reached"]
    assert record["env_steps"] == 400  # stopped after the first chunk, as the criterion was met there
    rows = [json.loads(line) for line in (tmp_path / "out" / "seed3" / "metrics.jsonl").read_text().splitlines()]
    assert record["first_check_wall_s"] == rows[0]["wall_s"] == record["in_run_time_to_target_s"]
    assert record["chunks"] == [{k: row[k] for k in time_to_result.CHUNK_KEYS} for row in rows]
    assert 0 < record["in_run_time_to_target_s"] < record["command_wall_s"]  # imports and writes come on top
    assert record["eval"]["episodes"] == 2 and record["eval"]["seed"] != 3
    assert result["device"] == "cpu"
