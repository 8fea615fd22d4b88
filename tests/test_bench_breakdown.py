"""`bench.compile_breakdown`: one record per config, each program traced, lowered, compiled and
called once; with --members K, a K-seed sweep's two programs."""

from __future__ import annotations

import json

import pytest

from bench import compile_breakdown

TINY = ["agent.hidden=[8]", "replay.capacity=256", "replay.batch_size=8", "train.num_envs=2",
        "train.total_env_steps=64", "train.chunk_env_steps=32", "train.learning_starts=16", "train.eval_envs=2"]


def test_a_sweep_breakdown_times_both_member_programs_and_names_its_study(tmp_path):
    argv = ["experiments/cartpole_dqn.toml", "--members", "2", "--no-cache", "--out", str(tmp_path),
            *[a for o in TINY for a in ("--set", o)]]
    (rec,) = compile_breakdown.main(argv)
    assert rec["study"] == "compile_breakdown_sweep2_cartpole_dqn"
    data = json.loads((tmp_path / "compile_breakdown_sweep2_cartpole_dqn_cpu.json").read_text(encoding="utf-8"))["data"]
    assert data["members"] == 2 and data["cache"] == "none"
    assert [p["program"] for p in data["programs"]] == ["init_members", "chunk_members"]
    for program in data["programs"]:
        assert all(program[k] > 0 for k in ("trace_s", "lower_s", "compile_s", "first_call_s", "hlo_ops"))
        assert not program["cache_hit"]
    # The chunk program holds the training scan and the greedy check's while loop (at least).
    assert data["programs"][1]["hlo_while_loops"] >= 2
    assert data["totals"]["compile_s"] == pytest.approx(sum(p["compile_s"] for p in data["programs"]))


def test_one_member_is_refused_in_one_line(capsys):
    with pytest.raises(SystemExit):
        compile_breakdown.main(["experiments/cartpole_dqn.toml", "--members", "1"])
    assert "--members 1: give 2 or more seeds" in capsys.readouterr().err
