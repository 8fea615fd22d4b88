"""`jaxrl-robots train | eval` end to end on one tiny Panda config (8 envs, 4 chunks of 400 steps).

Every run here compiles the same chunk program, so the file trains only four times: the
uninterrupted run, the interrupted run, its resume, and one SIGTERM'd subprocess. Everything else
reuses them or fails before compiling. `run.train` jits afresh on each call, so a persistent
compilation cache in a temporary folder lets the later runs (and the subprocess) load the first
run's executables instead of compiling them again.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import jax
import numpy as np
import pytest

from jaxrl_robots import checkpoint, config, run, rundir

from helpers import assert_one_line_error, call, forced_devices_env

pytestmark = pytest.mark.usefixtures("jax_cache_dir")

REPO = Path(__file__).resolve().parent.parent

TINY_TOML = """
[env]
name = "panda_reach"

[agent]
hidden = [16]

[replay]
capacity = 2000
batch_size = 32

[train]
seed = 0
num_envs = 8
total_env_steps = 1600
chunk_env_steps = 400
learning_starts = 400
eval_envs = 2
eval_episodes = 1

[eval]
episodes = 3
"""
NUM_CHUNKS = 4
CHUNK_FIELDS = {
    "chunk", "env_steps", "episodes", "train_success_rate", "train_mean_return", "train_mean_length", "updates",
    "loss", "eval_episodes", "eval_success_rate", "eval_mean_return", "eval_mean_length", "eval_steps", "chunk_s",
    "iterations_s", "wall_s", "eval_final_distance_m",  # the Panda's own metric at each greedy episode's last step
    "train_window_success", "train_window_peak", "train_window_reached_episodes", "train_window_reached_env_steps",
}
TIMING_FIELDS = {"chunk_s", "iterations_s", "wall_s"}


def read_rows(run_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (run_dir / run.METRICS_FILE).read_text().splitlines()]


def load_state(run_dir: Path):
    trainer, hparams = run.build(run.load_run_config(run_dir))
    return checkpoint.load(run_dir / run.CHECKPOINT_FILE, run.state_template(trainer, hparams))


def load_params(run_dir: Path):
    trainer, _ = run.build(run.load_run_config(run_dir))
    return checkpoint.load(run_dir / run.POLICY_FILE, run.policy_template(trainer))


def assert_bitwise_equal(a, b):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        if jax.numpy.issubdtype(x.dtype, jax.dtypes.prng_key):
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.fixture(scope="module")
def tiny_toml(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("exp") / "tiny.toml"
    path.write_text(TINY_TOML)
    return path


@pytest.fixture(scope="module")
def full_run(tmp_path_factory, tiny_toml, jax_cache_dir) -> SimpleNamespace:
    """The uninterrupted 4-chunk run through `jaxrl-robots train CONFIG --out DIR`."""
    run_dir = tmp_path_factory.mktemp("full") / "run"
    result = call("train", str(tiny_toml), "--out", str(run_dir), "--no-progress")
    return SimpleNamespace(dir=run_dir, **vars(result))


@pytest.fixture(scope="module")
def resumed_run(tmp_path_factory, tiny_toml, full_run) -> SimpleNamespace:
    """The same run, SIGINT'd after its second chunk, then `train --resume`d to the end."""
    run_dir = tmp_path_factory.mktemp("resumed") / "run"
    original_append = rundir.RunDir.append_metrics

    def append_then_interrupt(self, row):
        original_append(self, row)
        if row["chunk"] == 1:  # on the main thread, while chunk 1's files may still be in writing
            os.kill(os.getpid(), signal.SIGINT)  # lands on run.train's SignalFlag, as Ctrl-C would

    handler_before = signal.getsignal(signal.SIGINT)  # SIG_IGN where pytest runs in the background
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(rundir.RunDir, "append_metrics", append_then_interrupt)
        try:
            run.train(config.load(tiny_toml), run_dir, progress=False)
            stop = None
        except run.Interrupted as err:
            stop = err
    after_stop = SimpleNamespace(
        error=stop,
        files=sorted(p.name for p in run_dir.iterdir()),
        rows=read_rows(run_dir),
        meta=checkpoint.read_meta(run_dir / run.CHECKPOINT_FILE),
        sigint_handler=signal.getsignal(signal.SIGINT),
        handler_before=handler_before,
    )
    result = call("train", "--resume", str(run_dir), "--no-progress")
    return SimpleNamespace(dir=run_dir, after_stop=after_stop, **vars(result))


# ---- train ---------------------------------------------------------------------------------


def test_train_writes_every_run_file(full_run):
    assert full_run.rc == 0, full_run.stderr
    names = {p.name for p in full_run.dir.iterdir()}
    assert names == {run.CONFIG_FILE, run.METRICS_FILE, run.CHECKPOINT_FILE, run.POLICY_FILE, run.CURVE_FILE,
                     run.SUMMARY_FILE}
    assert (full_run.dir / run.CURVE_FILE).read_bytes().startswith(b"\x89PNG\r\n\x1a\n")


def test_train_saves_the_resolved_config(full_run, tiny_toml):
    assert config.load(full_run.dir / run.CONFIG_FILE) == config.load(tiny_toml)


def test_metrics_have_one_row_per_chunk_with_every_field(full_run):
    rows = read_rows(full_run.dir)
    assert [r["chunk"] for r in rows] == list(range(NUM_CHUNKS))
    assert all(set(r) == CHUNK_FIELDS for r in rows)
    assert [r["env_steps"] for r in rows] == [400.0, 800.0, 1200.0, 1600.0]
    # learning_starts = 400 env steps = 50 iterations of 8 envs: none in chunk 0, then one per iteration.
    assert [r["updates"] for r in rows] == [0.0, 50.0, 50.0, 50.0]
    assert all(r["eval_episodes"] == 2.0 and 0.0 <= r["eval_success_rate"] <= 1.0 for r in rows)
    walls = [r["wall_s"] for r in rows]
    assert walls == sorted(walls)
    assert all(0.0 < r["iterations_s"] <= r["chunk_s"] for r in rows)  # training, then the check
    # 2 envs, one episode each: the loop runs as long as the longer one.
    assert all(r["eval_mean_length"] <= r["eval_steps"] <= 2 * r["eval_mean_length"] for r in rows)


def test_summary_is_printed_and_written(full_run):
    summary = json.loads((full_run.dir / run.SUMMARY_FILE).read_text())
    assert json.loads(full_run.stdout) == summary
    rows = read_rows(full_run.dir)
    assert (summary["env"], summary["algo"], summary["seed"]) == ("panda_reach", "dqn", 0)
    assert summary["env_steps"] == 1600.0 and summary["stopped_early"] is False
    assert summary["episodes"] == sum(r["episodes"] for r in rows)
    assert summary["final_eval_success_rate"] == rows[-1]["eval_success_rate"]


def test_a_met_stop_criterion_ends_the_run_after_its_chunk(tmp_path, tiny_toml):
    """Any greedy return is >= -1e9: the run stops after chunk 0, and says so."""
    run_dir = tmp_path / "run"
    result = call("train", str(tiny_toml), "--out", str(run_dir), "--no-progress", "--set", "train.stop_return=-1e9")
    assert result.rc == 0, result.stderr
    summary = json.loads(result.stdout)
    rows = read_rows(run_dir)
    assert [r["chunk"] for r in rows] == [0]
    assert summary["stopped_early"] is True and summary["stop_return"] == -1e9
    assert summary["time_to_stop_success_s"] == rows[-1]["wall_s"]


def test_policy_file_holds_the_checkpointed_params(full_run):
    assert_bitwise_equal(load_params(full_run.dir), load_state(full_run.dir).agent.params)
    assert checkpoint.read_meta(full_run.dir / run.CHECKPOINT_FILE)["chunk"] == NUM_CHUNKS - 1


def test_best_chunk_ranks_by_success_then_return_and_keeps_the_earlier_tie():
    rows = [{"chunk": c, "eval_success_rate": s, "eval_mean_return": r}
            for c, (s, r) in enumerate([(0.5, 3.0), (1.0, -2.0), (1.0, -1.0), (1.0, -1.0), (0.0, 9.0)])]
    assert run.best_chunk(rows)["chunk"] == 2
    assert run.best_chunk([]) is None


def test_keep_best_saves_the_best_chunks_policy_and_trains_the_same(tmp_path, tiny_toml, full_run):
    """keep_best changes what policy.npz holds, not the training: the rows are the uninterrupted run's,
    and the policy is bit for bit that of a run cut after the best chunk."""
    best_dir, cut_dir = tmp_path / "best", tmp_path / "cut"
    result = call("train", str(tiny_toml), "--out", str(best_dir), "--no-progress", "--set", "train.keep_best=true")
    assert result.rc == 0, result.stderr
    rows = read_rows(best_dir)
    strip = lambda rs: [{k: v for k, v in r.items() if k not in TIMING_FIELDS} for r in rs]  # noqa: E731
    assert strip(rows) == strip(read_rows(full_run.dir))
    best = run.best_chunk(rows)["chunk"]
    summary = json.loads(result.stdout)
    assert summary["policy_chunk"] == best == checkpoint.read_meta(best_dir / run.POLICY_FILE)["chunk"]
    assert summary["policy_eval_success_rate"] == rows[best]["eval_success_rate"]
    assert best < NUM_CHUNKS - 1  # else this test would not tell the best from the last
    steps = (best + 1) * 400
    result = call("train", str(tiny_toml), "--out", str(cut_dir), "--no-progress",
                  "--set", f"train.total_env_steps={steps}")
    assert result.rc == 0, result.stderr
    assert_bitwise_equal(load_params(best_dir), load_params(cut_dir))
    assert not all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(load_params(best_dir)),
                                                        jax.tree.leaves(load_params(full_run.dir)), strict=True))


def test_envs_sharded_over_four_devices_train_as_on_one(tmp_path, tiny_toml, full_run):
    """train.shard_envs on 4 forced host devices: 2 envs per device, the rows and the params of the
    one-device run (up to the summation order of the per-chunk statistics)."""
    run_dir = tmp_path / "run"
    cmd = [sys.executable, "-m", "jaxrl_robots.cli", "train", str(tiny_toml), "--out", str(run_dir),
           "--no-progress", "--set", "train.shard_envs=true"]
    result = subprocess.run(cmd, env=forced_devices_env(4), capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["env_devices"] == 4
    got, want = read_rows(run_dir), read_rows(full_run.dir)
    assert [r["chunk"] for r in got] == [r["chunk"] for r in want]
    for g, w in zip(got, want, strict=True):
        for key in CHUNK_FIELDS - TIMING_FIELDS:
            assert g[key] == pytest.approx(w[key], rel=1e-5, abs=1e-5), key
    for a, b in zip(jax.tree.leaves(load_params(run_dir)), jax.tree.leaves(load_params(full_run.dir)), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)


def test_sharded_envs_that_do_not_divide_over_the_devices_are_refused(tmp_path, tiny_toml):
    run_dir = tmp_path / "run"
    cmd = [sys.executable, "-m", "jaxrl_robots.cli", "train", str(tiny_toml), "--out", str(run_dir),
           "--no-progress", "--set", "train.shard_envs=true", "--set", "train.num_envs=10"]
    result = subprocess.run(cmd, env=forced_devices_env(4), capture_output=True, text=True, timeout=300)
    assert result.returncode == 2, result.stderr
    assert "train.shard_envs" in result.stderr and "4 devices" in result.stderr
    assert not run_dir.exists()


# ---- eval ----------------------------------------------------------------------------------


def test_eval_prints_success_over_the_configured_episodes_at_a_held_out_seed(full_run):
    result = call("eval", str(full_run.dir))
    assert result.rc == 0, result.stderr
    out = json.loads(result.stdout)
    assert out["episodes"] == 3.0  # eval.episodes of the run's config
    assert out["seed"] == 0 + config.EvalConfig().seed_offset != 0
    assert 0.0 <= out["success_rate"] <= 1.0
    assert (out["success_rate"] * out["episodes"]).is_integer()


def test_eval_honours_requested_episodes_and_seed(full_run):
    out = json.loads(call("eval", str(full_run.dir), "--episodes", "2", "--seed", "5").stdout)
    assert (out["episodes"], out["seed"]) == (2.0, 5)


def test_eval_at_the_training_seed_is_refused(full_run):
    assert_one_line_error(call("eval", str(full_run.dir), "--seed", "0"), "training seed")


def test_eval_of_zero_episodes_is_refused(full_run):
    assert_one_line_error(call("eval", str(full_run.dir), "--episodes", "0"), "--episodes")


def test_eval_of_a_non_run_dir_is_refused(tmp_path):
    assert_one_line_error(call("eval", str(tmp_path)), "not a run directory")


# ---- bad input: exit 2, one line naming the field, no run directory ------------------------

BAD_SETS = [
    ("agent.foo=1", "agent.foo"),
    ("trainer.seed=1", "trainer"),
    ("train.num_envs=eight", "train.num_envs"),
    ("train.seed=1.5", "train.seed"),
    ("dqn.double=1", "dqn.double"),
    ("agent.lr=-0.001", "agent.lr"),
    ("replay.capacity=16", "replay.capacity"),
    ("train.chunk_env_steps=404", "train.chunk_env_steps"),
    ("agent.loss=l1", "agent.loss"),
    ("env.name=panda_fly", "env.name"),
    ("env.params.wingspan=1.0", "env.params.wingspan"),
]


@pytest.mark.parametrize(("override", "field"), BAD_SETS, ids=[b[0] for b in BAD_SETS])
def test_bad_config_exits_2_naming_the_field_and_creates_nothing(tmp_path, tiny_toml, override, field):
    out = tmp_path / "run"
    result = call("train", str(tiny_toml), "--set", override, "--out", str(out), "--no-progress")
    assert_one_line_error(result, f"error: {field}")
    assert not out.exists()


def test_bad_config_without_out_creates_no_default_run_dir(tmp_path, tiny_toml, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert_one_line_error(call("train", str(tiny_toml), "--set", "agent.lr=-1"), "agent.lr")
    assert list(tmp_path.iterdir()) == []


def test_missing_config_file_exits_2(tmp_path):
    assert_one_line_error(call("train", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "run")), "nope.toml")
    assert not (tmp_path / "run").exists()


def test_non_empty_out_dir_is_refused_and_left_alone(tmp_path, tiny_toml):
    (tmp_path / "notes.txt").write_text("keep me")
    result = call("train", str(tiny_toml), "--out", str(tmp_path), "--no-progress")
    assert_one_line_error(result, "not empty")
    assert [p.name for p in tmp_path.iterdir()] == ["notes.txt"]


def test_out_path_that_is_a_file_is_refused_and_left_alone(tmp_path, tiny_toml):
    (tmp_path / "run").write_text("keep me")
    assert_one_line_error(call("train", str(tiny_toml), "--out", str(tmp_path / "run"), "--no-progress"), "not empty")
    assert (tmp_path / "run").read_text() == "keep me"


# ---- resume --------------------------------------------------------------------------------


def test_resume_of_an_empty_dir_is_refused(tmp_path):
    assert_one_line_error(call("train", "--resume", str(tmp_path)), "not a run directory")
    assert list(tmp_path.iterdir()) == []


def test_resume_of_a_missing_dir_is_refused(tmp_path):
    assert_one_line_error(call("train", "--resume", str(tmp_path / "gone")), "not a run directory")
    assert not (tmp_path / "gone").exists()


def test_resume_with_config_or_set_is_refused(full_run, tiny_toml):
    assert_one_line_error(call("train", str(tiny_toml), "--resume", str(full_run.dir)), "--resume")
    assert_one_line_error(call("train", "--resume", str(full_run.dir), "--set", "train.seed=1"), "--resume")


def corrupt_truncate(path: Path):
    path.write_bytes(path.read_bytes()[:1000])


def corrupt_random(path: Path):
    path.write_bytes(np.random.default_rng(0).bytes(4000))


def corrupt_delete(path: Path):
    path.unlink()


@pytest.mark.parametrize(
    ("corrupt", "word"),
    [(corrupt_truncate, "corrupt"), (corrupt_random, "corrupt"), (corrupt_delete, "does not exist")],
    ids=["truncated", "random-bytes", "missing"],
)
def test_resume_from_a_bad_checkpoint_exits_2_with_one_line(tmp_path, full_run, corrupt, word):
    run_dir = tmp_path / "run"
    shutil.copytree(full_run.dir, run_dir)
    corrupt(run_dir / run.CHECKPOINT_FILE)
    metrics_before = (run_dir / run.METRICS_FILE).read_bytes()
    assert_one_line_error(call("train", "--resume", str(run_dir), "--no-progress"), word, run.CHECKPOINT_FILE)
    assert (run_dir / run.METRICS_FILE).read_bytes() == metrics_before


def test_resume_with_an_edited_config_does_not_fit_the_checkpoint(tmp_path, full_run):
    run_dir = tmp_path / "run"
    shutil.copytree(full_run.dir, run_dir)
    cfg = config.replace(run.load_run_config(run_dir), agent={"hidden": [32]})
    (run_dir / run.CONFIG_FILE).write_text(run.dump_toml(cfg))
    assert_one_line_error(call("train", "--resume", str(run_dir), "--no-progress"), "does not fit")


def test_sigint_stops_after_the_chunk_with_exit_130_and_a_checkpoint(resumed_run):
    stop = resumed_run.after_stop
    assert isinstance(stop.error, run.Interrupted) and stop.error.exit_code == 130
    assert stop.meta["chunk"] == 1
    assert [r["chunk"] for r in stop.rows] == [0, 1]
    assert {run.CONFIG_FILE, run.METRICS_FILE, run.CHECKPOINT_FILE, run.POLICY_FILE} <= set(stop.files)
    assert run.SUMMARY_FILE not in stop.files and not any(f.endswith(".tmp") for f in stop.files)
    assert stop.sigint_handler is stop.handler_before  # run.train put Ctrl-C's handler back


def test_resume_finishes_with_the_uninterrupted_params_bitwise(resumed_run, full_run):
    assert resumed_run.rc == 0, resumed_run.stderr
    assert_bitwise_equal(load_params(resumed_run.dir), load_params(full_run.dir))
    assert_bitwise_equal(load_state(resumed_run.dir), load_state(full_run.dir))


def test_resume_continues_metrics_without_duplicates(resumed_run, full_run):
    rows = read_rows(resumed_run.dir)
    assert [r["chunk"] for r in rows] == list(range(NUM_CHUNKS))
    assert rows[:2] == resumed_run.after_stop.rows  # the rows before the stop are kept as they were
    strip = lambda r: {k: v for k, v in r.items() if k not in TIMING_FIELDS}  # noqa: E731
    assert [strip(r) for r in rows] == [strip(r) for r in read_rows(full_run.dir)]
    summary = json.loads((resumed_run.dir / run.SUMMARY_FILE).read_text())
    assert summary["episodes"] == sum(r["episodes"] for r in rows)
    assert summary["wall_s"] >= resumed_run.after_stop.meta["wall_s"]  # wall time carries over


def test_sigterm_in_a_subprocess_exits_143_with_a_loadable_checkpoint(tmp_path, tiny_toml, jax_cache_dir):
    run_dir = tmp_path / "run"
    # 200 chunks, so the run is still going when the first checkpoint appears.
    argv = [sys.executable, "-m", "jaxrl_robots.cli", "train", str(tiny_toml), "--set", "train.total_env_steps=80000",
            "--out", str(run_dir), "--no-progress"]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
               JAX_COMPILATION_CACHE_DIR=str(jax_cache_dir))
    proc = subprocess.Popen(argv, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 100
        while not (run_dir / run.CHECKPOINT_FILE).exists():
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no checkpoint within 100 s"
            time.sleep(0.02)
        proc.send_signal(signal.SIGTERM)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 143, stderr
    assert stderr.strip().splitlines()[-1].startswith("jaxrl-robots: interrupted")
    chunk = checkpoint.read_meta(run_dir / run.CHECKPOINT_FILE)["chunk"]
    assert chunk < 199
    assert int(load_state(run_dir).iteration) == (chunk + 1) * 50
    assert [r["chunk"] for r in read_rows(run_dir)] == list(range(chunk + 1))
