"""The spherical robot's tables: Table 3's statistics, and `experiments.spherical_table3` (one run
per n, resumable; or every n in one program) on runs far too short to learn: what is checked is the
plumbing, the numbers come from `spherical_tables.table3`, checked here on hand-made results."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs_mjx import trajectories
from experiments import spherical_fig11, spherical_table3, spherical_tables
from jaxrl_robots import checkpoint, run

TINY = ["ddpg.actor_hidden=[8,8,8,8]", "ddpg.critic_hidden=[8,8,8,8,8]", "replay.capacity=64",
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


def test_table3_gives_lap_speed_and_every_reading_over_full_laps_only():
    result = {"path_pct": np.array([100.0, 40.0, 100.0]), "error": np.array([0.001, 0.5, 0.003]),
              "steps": np.array([200, 50, 400]), "length_m": np.array([10.0, 1.0, 10.0]),
              "desired_length_m": np.array([10.0, 10.0, 10.0])}
    result.update(spherical_tables.lap_speed(result, 0.05))
    np.testing.assert_allclose(result["time_s"], [10.0, 2.5, 20.0])
    np.testing.assert_allclose(result["speed_m_s"], [1.0, 0.4, 0.5])
    result["error_whole_run"] = np.array([0.02, 9.0, 0.04])
    row = spherical_tables.table3(result)
    assert row["lap_time_s"] == pytest.approx(15.0) and row["lap_speed_m_s"] == pytest.approx(0.75)
    assert (row["lap_speed_min_m_s"], row["lap_speed_max_m_s"]) == pytest.approx((0.5, 1.0))
    assert row["readings"] == {"whole_run": pytest.approx({"mean": 0.03, "max": 0.04})}
    table_rows = spherical_tables.rows(result, ["a", "b", "c"])
    assert table_rows[1]["speed_m_s"] == pytest.approx(0.4) and table_rows[2]["error_whole_run"] == pytest.approx(0.04)


def test_format_rows_prints_ours_beside_the_paper():
    rows = [{"n": 7, "fully_traversed": 99, "curves": 100, "min": 1e-4, "max": 2e-3, "mean": 5e-4, "std": 1e-4},
            {"n": 1, "fully_traversed": 0, "curves": 100}]
    lines = spherical_table3.format_rows(rows).splitlines()
    assert lines[1].split() == ["7", "99", "/", "100", "0.000100", "0.002000", "0.000500", "0.000100", "0.002794",
                                "100"]
    assert lines[2].split() == ["1", "0", "/", "100", "-", "-", "-", "-", "-", "0"]


def fake_train(calls: list):
    """A stand-in for `run.train` that leaves what it leaves for table3 (config.toml, a checkpoint,
    the untrained policy.npz, summary.json) without training, and records its calls: the per-n
    plumbing is checked here; training itself in tests/test_cli.py, and a real table3 program below."""

    def train(cfg, run_dir, resume=False, progress=True):
        calls.append((cfg, Path(run_dir), resume))
        run_dir = Path(run_dir)
        cfg = run.load_run_config(run_dir) if cfg is None else cfg
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / run.CONFIG_FILE).write_text(run.dump_toml(cfg), encoding="utf-8")
        (run_dir / run.CHECKPOINT_FILE).write_bytes(b"")
        trainer, _ = run.build(cfg)
        state = trainer.agent.init(jax.random.key(cfg.train.seed))
        checkpoint.save(run_dir / run.POLICY_FILE, getattr(state, trainer.agent.policy_field), meta={})
        (run_dir / run.SUMMARY_FILE).write_text("{}", encoding="utf-8")

    return train


def fake_laps(scored: list):
    """A stand-in for `follow_greedy` that records what it was asked to lap (the real one laps in
    the one-program fixture below): every curve fully traversed, Error 0.001."""

    def follow_greedy(env, agent, agent_state, curves):
        scored.append((env.spec.obs_shape[0], agent.obs_dim, curves.shape[0]))
        return {"path_pct": np.full(curves.shape[0], 100.0), "error": np.full(curves.shape[0], 0.001)}

    return follow_greedy


@pytest.fixture
def table3_per_n(tmp_path, monkeypatch):
    calls, scored = [], []
    monkeypatch.setattr(spherical_table3.run, "train", fake_train(calls))
    monkeypatch.setattr(spherical_tables, "follow_greedy", fake_laps(scored))
    argv = ["--out", str(tmp_path), "--points", "3,2", "--curves", "2", "--no-progress",
            *[a for o in TINY for a in ("--set", o)]]
    rows = spherical_table3.main(argv)
    return tmp_path, argv, rows, calls, scored


def test_table3_trains_one_run_per_n_with_its_observation(table3_per_n):
    out, _, rows, calls, scored = table3_per_n
    assert [(dict(c.env.params)["num_points"], d, resume) for c, d, resume in calls] == [
        (3, out / "n_3", False), (2, out / "n_2", False)]
    for n in (3, 2):
        trainer, _ = run.build(run.load_run_config(out / f"n_{n}"))
        assert trainer.agent.obs_dim == 36 + 2 * n  # eq. (4.1)
    assert scored == [(42, 42, 2), (40, 40, 2)]  # each n's policy laps in an env of its own observation
    assert [r["n"] for r in rows] == [3, 2] and all(r["curves"] == 2 and r["fully_traversed"] == 2 for r in rows)
    saved = json.loads((out / "table3.json").read_text(encoding="utf-8"))
    assert saved["rows"] == rows and saved["seed"] == spherical_tables.SEED


def test_table3_rerun_redoes_nothing_and_resumes_a_cut_run(table3_per_n, monkeypatch):
    out, argv, rows, calls, _ = table3_per_n
    calls.clear()
    monkeypatch.setattr(spherical_tables, "follow_greedy", lambda *a, **k: pytest.fail("scored again"))
    assert spherical_table3.main(argv) == rows and not calls  # finished and scored: nothing redone
    (out / "n_3" / run.SUMMARY_FILE).unlink()  # as if cut after a chunk: the checkpoint is there
    (out / "n_3" / spherical_table3.ROW_FILE).unlink()
    no_laps = {"path_pct": np.zeros(2), "error": np.ones(2)}
    monkeypatch.setattr(spherical_tables, "follow_greedy", lambda *a, **k: no_laps)
    spherical_table3.main(argv)
    assert [(c, d, resume) for c, d, resume in calls] == [(None, out / "n_3", True)]


@pytest.mark.parametrize(("points", "message"), [("3,100", "num_points = 100"), ("3,3", "each n once")])
def test_table3_refuses_a_bad_n_before_training(tmp_path, capsys, points, message):
    with pytest.raises(SystemExit):
        spherical_table3.main(["--out", str(tmp_path), "--points", points, *[a for o in TINY for a in ("--set", o)]])
    assert message in capsys.readouterr().err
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


def test_table3_in_one_program_laps_every_member_with_one_compiled_program(table3_one_program):
    """The members' agents differ in agent.obs_features only, a traced field that the greedy policy
    does not read: `untraced` makes them one static agent, with the same greedy actions, so the
    scoring compiles `_greedy_laps` once for every n."""
    out, _, _ = table3_one_program
    loaded = [run.load_policy(out / spherical_table3.SWEEP_DIR / "members" / str(i)) for i in (0, 1)]
    agents = [trainer.agent for _, trainer, _ in loaded]
    assert agents[0] != agents[1]
    assert spherical_tables.untraced(agents[0]) == spherical_tables.untraced(agents[1])
    assert spherical_tables.untraced(agents[0]).agent.obs_features == 0
    assert spherical_tables._greedy_laps._cache_size() == 1
    obs = jax.random.normal(jax.random.key(1), (3, agents[0].obs_dim))
    for (_, trainer, agent_state) in loaded:
        np.testing.assert_array_equal(np.asarray(spherical_tables.untraced(trainer.agent).greedy(agent_state, obs)),
                                      np.asarray(trainer.agent.greedy(agent_state, obs)))


def test_table3_in_one_program_keeps_a_finished_sweep_and_refuses_another(table3_one_program, monkeypatch):
    out, argv, rows = table3_one_program
    monkeypatch.setattr(spherical_table3.sweep, "train_sweep", lambda *a, **k: pytest.fail("trained again"))
    monkeypatch.setattr(spherical_tables, "follow_greedy", lambda *a, **k: pytest.fail("scored again"))
    assert spherical_table3.main(argv) == rows
    swapped = [a if a != "2,3" else "3,2" for a in argv]  # each n finds its own member, in any order
    assert spherical_table3.main(swapped) == rows[::-1]
    other = [a if a != "2,3" else "1,3" for a in argv]
    with pytest.raises(SystemExit, match="another config or other n"):
        spherical_table3.main(other)
    with pytest.raises(SystemExit, match="do not --set it"):
        spherical_table3.main([*argv, "--set", "agent.obs_features=40"])


def test_table3_in_one_program_keeps_each_members_best_chunk(table3_one_program):
    out, _, _ = table3_one_program
    sweep_dir = out / spherical_table3.SWEEP_DIR
    assert run.load_run_config(sweep_dir).train.keep_best  # set by --one-program, not by TINY
    assert json.loads((sweep_dir / "summary.json").read_text(encoding="utf-8"))["keep_best"] is True


def test_fig11_laps_every_checkpoint_as_the_tables_lap_one_policy(table3_one_program, tmp_path):
    out, _, _ = table3_one_program
    run_dir = out / spherical_table3.SWEEP_DIR / "members" / "1"  # n = 3
    table = spherical_fig11.main([str(run_dir), "--out", str(tmp_path)])
    assert [r["chunk"] for r in table] == [0, 1] and [r["env_steps"] for r in table] == [4.0, 8.0]
    assert (tmp_path / "fig11.png").read_bytes()[:4] == b"\x89PNG"
    # policy.npz is the member's kept checkpoint: lapped alone, it gives that checkpoint's lap.
    kept = json.loads((out / spherical_table3.SWEEP_DIR / "members.json").read_text(encoding="utf-8"))[1]
    named, cfg = spherical_tables.policies([str(run_dir)], baseline=False)
    env, policy = named[str(run_dir)]
    assert env.config == dataclasses.replace(cfg, curve="random", curve_bank=0)
    # Lapped as Table 3 laps a policy (`follow_greedy`, the program the fixture's scoring compiled:
    # the same env and agent, two curves; the env's own curve setting is not read by a lap).
    _, trainer, agent_state = run.load_policy(run_dir)
    circle = trajectories.classic_curves(cfg.curve_points)["circle"]
    obs = jax.random.normal(jax.random.key(0), (3, *env.spec.obs_shape))
    np.testing.assert_array_equal(np.asarray(policy(obs)), np.asarray(trainer.agent.greedy(agent_state, obs)))
    alone = spherical_tables.follow_greedy(spherical_tables.eval_env(trainer), trainer.agent, agent_state,
                                           jnp.stack([circle, circle]))
    assert table[kept["policy_chunk"]]["path_pct"] == pytest.approx(float(alone["path_pct"][0]), abs=1e-6)
    # In float32, with a batch axis more in the vmapped program, MJX sums in another order.
    assert table[kept["policy_chunk"]]["error"] == pytest.approx(float(alone["error"][0]), rel=1e-3)
