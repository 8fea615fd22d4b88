"""`jaxrl-robots plot`: several runs and a sweep on one figure, the sweep's grid points as the
IQM over seeds with a bootstrap band. Built from hand-written run and sweep directories (no
training), plus a committed sweep."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from jaxrl_robots import compare, sweep

from helpers import assert_one_line_error, call

REPO = Path(__file__).resolve().parent.parent
Image = pytest.importorskip("PIL.Image")


def write_run(run_dir: Path, success: list[float], chunk_steps: float = 1000.0) -> None:
    run_dir.mkdir()
    rows = [{"chunk": c, "env_steps": chunk_steps * (c + 1), "eval_success_rate": s, "eval_mean_return": 10 * s,
             "wall_s": 2.0 * (c + 1)} for c, s in enumerate(success)]
    (run_dir / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))


def write_sweep(sweep_dir: Path, success: np.ndarray, lrs: list[float]) -> None:
    """success: (K, C) per member; members alternate between the `lrs`."""
    sweep_dir.mkdir()
    k, c = success.shape
    members = [{"seed": i // len(lrs), "values": {"agent.lr": lrs[i % len(lrs)]}} for i in range(k)]
    metrics = {"env_steps": [[500.0 * (j + 1) for j in range(c)]] * k, "eval_success_rate": success.tolist(),
               "eval_mean_return": (10 * success).tolist()}
    (sweep_dir / "metrics.json").write_text(json.dumps({"members": members, "metrics": metrics}))
    (sweep_dir / "summary.json").write_text(json.dumps({"compile_s": 3.0, "run_s": 12.0}))


def test_plot_two_runs_and_a_sweep(tmp_path):
    write_run(tmp_path / "a", [0.0, 0.5, 1.0])
    write_run(tmp_path / "b", [0.1, 0.2, 0.3, 0.9])
    rng = np.random.default_rng(0)
    success = rng.uniform(0, 1, size=(8, 5))
    write_sweep(tmp_path / "s", success, [1e-3, 1e-4])
    out = tmp_path / "figs" / "compare.png"
    result = call("plot", str(tmp_path / "a"), str(tmp_path / "b"), str(tmp_path / "s"), "--out", str(out))
    assert result.rc == 0, result.stderr
    drawn = json.loads(result.stdout)
    with Image.open(out) as figure:
        assert figure.format == "PNG" and figure.width > 600 and figure.height > 300
    labels = [c["label"] for c in drawn["curves"]]
    assert labels[:2] == ["a", "b"]
    assert len(labels) == 4 and all("IQM of 4 seeds" in label for label in labels[2:])
    assert [c["final"] for c in drawn["curves"][:2]] == [1.0, 0.9]
    for point, lr in zip(drawn["curves"][2:], [1e-3, 1e-4], strict=True):
        assert f"agent.lr={lr:g}" in point["label"]
        members = success[[i for i in range(8) if i % 2 == (0 if lr == 1e-3 else 1)], -1]
        assert point["final"] == pytest.approx(sweep.interquartile_mean(members))


def test_iqm_band_contains_the_iqm_and_narrows_with_agreeing_seeds():
    values = np.asarray([[0.0, 0.2], [0.4, 0.2], [0.8, 0.2], [1.0, 0.2], [0.6, 0.2]])
    centre, low, high = compare.iqm_band(values)
    assert centre[0] == pytest.approx(sweep.interquartile_mean(values[:, 0]))
    assert low[0] < centre[0] < high[0]
    assert low[1] == centre[1] == high[1] == pytest.approx(0.2)  # all seeds agree: no spread
    one = compare.iqm_band(values[:1])
    np.testing.assert_array_equal(one[0], one[1])


def test_plot_a_committed_sweep_and_run_by_return(tmp_path):
    out = tmp_path / "committed.png"
    result = call("plot", str(REPO / "experiments/results/balancer_ddpg"),
                  str(REPO / "experiments/results/balancer_sweep_h100/ddpg"), "--out", str(out), "--metric", "return")
    assert result.rc == 0, result.stderr
    drawn = json.loads(result.stdout)
    assert drawn["metric"] == "eval_mean_return" and len(drawn["curves"]) == 2
    assert out.stat().st_size > 10_000


def test_plot_refuses_a_directory_without_metrics(tmp_path):
    assert_one_line_error(call("plot", str(tmp_path), "--out", str(tmp_path / "x.png")), "neither a run directory")
    assert not (tmp_path / "x.png").exists()
