"""The spherical robot's tables: Table 3's statistics, and `experiments.spherical_table3` (one run
per n, resumable) on a run far too short to learn: what is checked is the plumbing, the numbers
come from `spherical_tables.table3`, checked here on hand-made results."""

from __future__ import annotations

import dataclasses
import json

import jax
import numpy as np
import pytest

from envs_mjx import trajectories
from envs_mjx.spherical import Spherical
from experiments import spherical_fig11, spherical_table3, spherical_tables
from jaxrl_robots import checkpoint, run

TINY = ["agent.actor_hidden=[8,8,8,8]", "agent.critic_hidden=[8,8,8,8,8]", "replay.capacity=64",
        "replay.batch_size=4", "train.num_envs=2", "train.total_env_steps=8", "train.chunk_env_steps=4",
        "train.learning_starts=4", "train.eval_envs=1", "train.stop_success=0", "env.params.max_steps=5",
        "env.params.curve_bank=4", "train.policy_history=true"]


def test_table3_counts_full_laps_and_takes_error_over_them_only():
    result = {"path_pct": np.array([100.0, 99.0, 100.0, 100.0]), "error": np.array([0.001, 0.5, 0.003, 0.002])}
    row = spherical_tables.table3(result)
    assert row == pytest.approx({"min": 0.001, "max": 0.003, "mean": 0.002, "std": np.std([0.001, 0.003, 0.002]),
                                 "fully_traversed": 3, "curves": 4})
    assert spherical_tables.table3({"path_pct": np.array([50.0]), "error": np.array([0.1])}) == {
        "fully_traversed": 0, "curves": 1}


def test_format_rows_prints_ours_beside_the_paper():
    rows = [{"n": 7, "fully_traversed": 99, "curves": 100, "min": 1e-4, "max": 2e-3, "mean": 5e-4, "std": 1e-4},
            {"n": 1, "fully_traversed": 0, "curves": 100}]
    lines = spherical_table3.format_rows(rows).splitlines()
    assert lines[1].split() == ["7", "99", "/", "100", "0.000100", "0.002000", "0.000500", "0.000100", "0.002794",
                                "100"]
    assert lines[2].split() == ["1", "0", "/", "100", "-", "-", "-", "-", "-", "0"]


@pytest.fixture(scope="module")
def table3_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("table3")
    argv = ["--out", str(out), "--points", "3", "--curves", "2", "--no-progress",
            *[a for o in TINY for a in ("--set", o)]]
    rows = spherical_table3.main(argv)
    return out, argv, rows


def test_table3_trains_one_run_per_n_with_its_observation(table3_run):
    out, _, rows = table3_run
    run_dir = out / "n_3"
    cfg = run.load_run_config(run_dir)
    assert dict(cfg.env.params)["num_points"] == 3
    trainer, _ = run.build(cfg)
    params = checkpoint.load(run_dir / run.POLICY_FILE, run.policy_template(trainer))
    first_layer = jax.tree.leaves(params)
    assert any(leaf.shape == (36 + 2 * 3, 8) for leaf in first_layer)  # eq. (4.1): 36 + 2n inputs
    assert [r["n"] for r in rows] == [3] and rows[0]["curves"] == 2
    saved = json.loads((out / "table3.json").read_text(encoding="utf-8"))
    assert saved["rows"] == rows and saved["seed"] == spherical_tables.SEED


def test_table3_rerun_redoes_nothing_and_resumes_a_cut_run(table3_run, monkeypatch):
    out, argv, rows = table3_run
    policy_bytes = (out / "n_3" / run.POLICY_FILE).read_bytes()
    calls = []
    monkeypatch.setattr(spherical_table3.run, "train", lambda *a, **k: calls.append((a, k)))
    monkeypatch.setattr(spherical_tables, "follow_greedy", lambda *a, **k: pytest.fail("scored again"))
    assert spherical_table3.main(argv) == rows and not calls  # finished and scored: nothing redone
    assert (out / "n_3" / run.POLICY_FILE).read_bytes() == policy_bytes
    (out / "n_3" / run.SUMMARY_FILE).unlink()  # as if cut after a chunk: the checkpoint is there
    (out / "n_3" / spherical_table3.ROW_FILE).unlink()
    no_laps = {"path_pct": np.zeros(2), "error": np.ones(2)}
    monkeypatch.setattr(spherical_tables, "follow_greedy", lambda *a, **k: no_laps)
    spherical_table3.main(argv)
    assert len(calls) == 1 and calls[0][1]["resume"] is True and calls[0][0] == (None, out / "n_3")


def test_table3_refuses_a_bad_n_before_training(tmp_path, capsys):
    with pytest.raises(SystemExit):
        spherical_table3.main(["--out", str(tmp_path), "--points", "3,100", *[a for o in TINY for a in ("--set", o)]])
    assert "num_points = 100" in capsys.readouterr().err
    assert not list(tmp_path.glob("n_*"))


@pytest.fixture(scope="module")
def table3_one_program(tmp_path_factory):
    out = tmp_path_factory.mktemp("table3_one")
    argv = ["--out", str(out), "--points", "2,3", "--curves", "2", "--one-program", "--no-progress",
            *[a for o in TINY for a in ("--set", o)]]
    rows = spherical_table3.main(argv)
    return out, argv, rows


def test_table3_in_one_program_trains_each_n_as_a_sweep_member(table3_one_program):
    out, _, rows = table3_one_program
    assert [r["n"] for r in rows] == [2, 3] and all(r["curves"] == 2 for r in rows)
    for i, n in enumerate((2, 3)):
        member = out / spherical_table3.SWEEP_DIR / "members" / str(i)
        cfg = run.load_run_config(member)
        assert dict(cfg.env.params)["num_points"] == 3 and cfg.agent.obs_features == 36 + 2 * n
        trainer, _ = run.build(cfg)
        actor = checkpoint.load(member / run.POLICY_FILE, run.policy_template(trainer))
        w = np.asarray(actor["trunk"][0]["w"])  # (36 + 2 * 3, 8): every member sees 3 points ...
        assert w.shape == (42, 8)
        assert np.all(w[36 + 2 * n:] == 0.0) and np.all(np.any(w[:36 + 2 * n] != 0.0, axis=1))  # ... reads n
        assert json.loads((member / spherical_table3.ROW_FILE).read_text(encoding="utf-8")) == rows[i]


def test_table3_in_one_program_keeps_a_finished_sweep_and_refuses_another(table3_one_program, monkeypatch):
    out, argv, rows = table3_one_program
    monkeypatch.setattr(spherical_table3.sweep, "train_sweep", lambda *a, **k: pytest.fail("trained again"))
    monkeypatch.setattr(spherical_tables, "follow_greedy", lambda *a, **k: pytest.fail("scored again"))
    assert spherical_table3.main(argv) == rows
    other = [a if a != "2,3" else "1,3" for a in argv]
    with pytest.raises(SystemExit, match="another config or other n"):
        spherical_table3.main(other)


def test_fig11_laps_every_checkpoint_as_the_tables_lap_one_policy(table3_run, tmp_path):
    out, _, _ = table3_run
    run_dir = out / "n_3"
    table = spherical_fig11.main([str(run_dir), "--out", str(tmp_path)])
    assert [r["chunk"] for r in table] == [0, 1] and [r["env_steps"] for r in table] == [4.0, 8.0]
    assert (tmp_path / "fig11.png").read_bytes()[:4] == b"\x89PNG"
    # The last checkpoint is policy.npz (keep_best off): lapped alone, it gives the same lap.
    named, cfg = spherical_tables.policies([str(run_dir)], baseline=False)
    env = Spherical(dataclasses.replace(cfg, curve="circle"))
    circle = trajectories.classic_curves(cfg.curve_points)["circle"][None]
    alone = spherical_tables.follow(env, named[str(run_dir)][1], circle)
    assert table[-1]["path_pct"] == pytest.approx(float(alone["path_pct"][0]), abs=1e-6)
    # In float32, with a batch axis more in the vmapped program, MJX sums in another order.
    assert table[-1]["error"] == pytest.approx(float(alone["error"][0]), rel=1e-3)
