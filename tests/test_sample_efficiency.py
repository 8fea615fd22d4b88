"""experiments.sample_efficiency on hand-made chunk rows: episodes and env steps to the greedy stop,
the bracket of the first successful training episode, and the loop's exact training-window count."""

from __future__ import annotations

import json

from experiments import sample_efficiency


def _row(chunk, episodes, train_success, eval_success, reached=-1.0):
    return {"chunk": chunk, "env_steps": 100.0 * (chunk + 1), "episodes": episodes,
            "train_success_rate": train_success, "eval_success_rate": eval_success,
            "train_window_reached_episodes": reached, "train_window_reached_env_steps": 100.0 * (chunk + 1)
            if reached >= 0 else -1.0}


def test_episodes_to_the_stop_and_to_the_first_training_success():
    rows = [_row(0, 50, 0.0, 0.0), _row(1, 40, 0.025, 0.5, reached=61.0), _row(2, 30, 0.5, 0.97), _row(3, 20, 1.0, 1.0)]
    out = sample_efficiency.efficiency(rows, stop_success=0.95)
    assert out["to_stop"] == {"chunk": 2, "episodes": 120.0, "env_steps": 300.0}
    assert out["first_success"] == {"chunk": 1, "episodes_before": 50.0, "episodes_through": 90.0,
                                    "env_steps_through": 200.0}
    assert out["window_reached"] == {"chunk": 1, "episodes": 61.0, "env_steps": 200.0}
    assert (out["episodes"], out["env_steps"]) == (140.0, 400.0)


def test_nothing_reached_is_none_and_a_sweep_is_one_entry_per_member(tmp_path):
    out = sample_efficiency.efficiency([_row(0, 10, 0.0, 0.9)], stop_success=0.95)
    assert out["to_stop"] is None and out["first_success"] is None and out["window_reached"] is None
    names = ("env_steps", "episodes", "train_success_rate", "eval_success_rate")
    members = [[_row(c, 10, 0.1 * m, 1.0 * m) for c in range(2)] for m in range(2)]
    (tmp_path / "metrics.json").write_text(json.dumps({"members": [{}, {}], "metrics": {
        n: [[r[n] for r in rows] for rows in members] for n in names}}))
    (tmp_path / "config.toml").write_text("[train]\nstop_success = 0.95\n")
    report = sample_efficiency.of_directory(tmp_path)
    assert report["stop_success"] == 0.95
    assert report["members"][0]["to_stop"] is None and report["members"][0]["first_success"] is None
    assert report["members"][1]["to_stop"] == {"chunk": 0, "episodes": 10.0, "env_steps": 100.0}


def test_kept_is_the_last_chunk_or_with_keep_best_the_earliest_best_check():
    rows = [_row(0, 10, 0.0, 0.5), _row(1, 20, 0.0, 1.0), _row(2, 30, 0.0, 1.0), _row(3, 40, 0.0, 0.9)]
    for row, ret in zip(rows, (5.0, 1.0, 3.0, 9.0), strict=True):
        row["eval_mean_return"] = ret
    assert sample_efficiency.efficiency(rows, 0.95)["kept"] == {"chunk": 3, "episodes": 100.0, "env_steps": 400.0}
    # success first, then return: chunk 2 (1.0, 3.0) ranks above chunk 1 (1.0, 1.0) and chunk 3 (0.9, 9.0)
    assert sample_efficiency.efficiency(rows, 0.95, keep_best=True)["kept"] == {
        "chunk": 2, "episodes": 60.0, "env_steps": 300.0}
    rows[2]["eval_mean_return"] = 1.0  # equal checks: the earliest is kept
    assert sample_efficiency.efficiency(rows, 0.95, keep_best=True)["kept"]["chunk"] == 1
    assert sample_efficiency.efficiency([], 0.95, keep_best=True)["kept"] is None
