"""Faults and bad input (issue 43): every failure is one line and an exit code, and no fault costs a
good file. Tables of cases, each asserting the exit code, the single message line (no traceback),
and the files left; subprocesses where a real process is needed (signals, SIGKILL, the lock,
stdout of an import), the CLI in-process elsewhere.

Exit codes: 2 bad input, 3 non-finite, 4 I/O, 130 / 143 signals (jaxrl_robots/cli.py)."""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import json
import os
import re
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

import envs_mjx
from envs_mjx import core
from jaxrl_robots import checkpoint, cli, config, run
from jaxrl_robots.policy_runtime import Policy, PolicyFileError

from helpers import TINY_CARTPOLE_TOML, call

REPO = Path(__file__).resolve().parent.parent
START_LINE = "jaxrl-robots: training "  # the run directory, printed on stderr once a run starts
COMPILE_LINE = "jaxrl-robots: compiled "  # printed once the programs are compiled
TIMING_FIELDS = {"chunk_s", "iterations_s", "wall_s"}


def message_lines(stderr: str) -> list[str]:
    """stderr's lines but the run's start line and its compile line."""
    return [line for line in stderr.splitlines() if line.strip() and not line.startswith((START_LINE, COMPILE_LINE))]


def assert_one_line(result, rc: int, *words: str) -> str:
    """Exit code `rc`, nothing on stdout, no traceback, one message line holding `words`."""
    assert result.rc == rc, result
    assert result.stdout == "", result.stdout
    assert "Traceback" not in result.stderr, result.stderr
    lines = message_lines(result.stderr)
    assert len(lines) == 1, result.stderr
    for word in words:
        assert word in lines[0], lines[0]
    return lines[0]


def leftover_tmp(path: Path) -> list[Path]:
    return sorted(path.rglob("*.tmp")) if path.exists() else []


@pytest.fixture(scope="module")
def tiny_toml(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("exp") / "tiny.toml"
    path.write_text(TINY_CARTPOLE_TOML)
    return path


@pytest.fixture(scope="module")
def proc_env(jax_cache_dir) -> dict:
    """Subprocesses on the CPU sharing this module's compilation cache, small programs included."""
    return dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
                JAX_PLATFORMS="cpu", JAX_COMPILATION_CACHE_DIR=str(jax_cache_dir),
                JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0", JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")


def cli_argv(*args: str) -> list[str]:
    return [sys.executable, "-m", "jaxrl_robots.cli", *args]


def run_cli(proc_env, *args: str, cwd: Path = REPO, timeout: float = 300) -> SimpleNamespace:
    start = time.monotonic()
    done = subprocess.run(cli_argv(*args), cwd=cwd, env=proc_env, capture_output=True, text=True, timeout=timeout)
    return SimpleNamespace(rc=done.returncode, stdout=done.stdout, stderr=done.stderr, wall_s=time.monotonic() - start)


@pytest.fixture(scope="module")
def good_run(tmp_path_factory, tiny_toml, jax_cache_dir) -> Path:
    """A finished two-chunk tiny cartpole run (in-process)."""
    run_dir = tmp_path_factory.mktemp("good") / "run"
    result = call("train", str(tiny_toml), "--out", str(run_dir), "--no-progress")
    assert result.rc == 0, result.stderr
    return run_dir


def half_done_copy(good_run: Path, dest: Path, **train: object) -> Path:
    """A copy of the good run whose config asks for twice the env steps: two of four chunks done."""
    shutil.copytree(good_run, dest)
    cfg = run.load_run_config(dest)
    cfg = config.replace(cfg, train={"total_env_steps": 2 * cfg.train.total_env_steps, **train})
    (dest / run.CONFIG_FILE).write_text(run.dump_toml(cfg))
    return dest


# ---- bad input: one line, exit 2, nothing written --------------------------------------------

BAD_TRAIN_INPUT = [
    ("train.num_envs=0", "train.num_envs"),
    ("train.chunk_env_steps=0", "train.chunk_env_steps"),
    ("train.eval_episodes=0", "train.eval_episodes"),
    ("replay.capacity=100000000000", "replay.capacity"),
    ("replay.capacity=1e9", "replay.capacity"),
    ("replay.capacity=1000000000", "replay.capacity"),  # fits an int32, not the host: the memory check
    ("train.seed=99999999999999999999", "train.seed"),
    ("train.total_env_steps=4294967296", "train.total_env_steps"),
    ("env.params.x_threshold_m=-1", "env.params.x_threshold_m"),
    ("env.params.gravity=nan", "env.params.gravity"),
    ("env.params.max_steps=0", "env.params.max_steps"),
]


@pytest.mark.parametrize(("override", "field"), BAD_TRAIN_INPUT, ids=[o for o, _ in BAD_TRAIN_INPUT])
def test_bad_train_input_is_one_line_exit_2_and_no_run_dir(tmp_path, tiny_toml, override, field):
    run_dir = tmp_path / "run"
    start = time.monotonic()
    assert_one_line(call("train", str(tiny_toml), "--set", override, "--out", str(run_dir), "--no-progress"), 2,
                    "jaxrl-robots: error: ", field)
    assert time.monotonic() - start < 10  # refused before anything is allocated or compiled
    assert not run_dir.exists()


def test_the_memory_check_names_the_estimate_and_fails_fast_in_a_process(tmp_path, tiny_toml, proc_env):
    result = run_cli(proc_env, "train", str(tiny_toml), "--set", "replay.capacity=1000000000",
                     "--out", str(tmp_path / "run"), "--no-progress", timeout=60)
    line = assert_one_line(result, 2, "replay.capacity = 1000000000", "GB", "host memory")
    assert result.wall_s < 30, line  # the process's start-up included; no allocation of 44 GB
    assert not (tmp_path / "run").exists()


def test_memory_check_against_a_device_of_given_size(tiny_toml):
    cfg = config.load(tiny_toml)
    trainer, hparams = run.build(cfg)
    template = run.state_template(trainer, hparams)
    need = run.STATE_COPIES * run.tree_bytes(template)
    run.check_memory(cfg, template, available=(need, "test memory"))
    with pytest.raises(config.ConfigError, match=r"^replay.win_capacity = 50000: .* test memory$"):
        run.check_memory(cfg, template, available=(need - 1, "test memory"))
    with pytest.raises(config.ConfigError, match="16 members'"):
        run.check_memory(cfg, template, members=16, available=(need * 8, "test memory"))


def out_range_values(allowed: core.Range, integer: bool) -> list:
    """Values just outside a declared range (and NaN for float settings)."""
    values = [] if integer else [float("nan")]
    for end, is_open, step in ((allowed.low, allowed.low_open, -1), (allowed.high, allowed.high_open, 1)):
        if np.isfinite(end):
            values.append(int(end) if is_open else int(end) + step if integer else end if is_open else end + step)
    return values


ENV_SETTINGS = [(name, field) for name in envs_mjx.names()
                for field in core.numeric_fields(getattr(__import__(envs_mjx._REGISTRY[name][0], fromlist=["_"]),
                                                         envs_mjx._REGISTRY[name][2]))]


@pytest.mark.parametrize(("env_name", "field"), ENV_SETTINGS, ids=[f"{n}.{f}" for n, f in ENV_SETTINGS])
def test_every_env_setting_declares_its_range_and_refuses_values_outside(env_name, field):
    module_name, _, config_name = envs_mjx._REGISTRY[env_name]
    settings_type = getattr(__import__(module_name, fromlist=["_"]), config_name)
    assert field in settings_type.RANGES, f"{config_name}.{field} declares no range"
    allowed = settings_type.RANGES[field]
    default = getattr(settings_type(), field)
    assert allowed.allows(default), (field, default, allowed.text)
    for value in out_range_values(allowed, isinstance(default, int)):
        with pytest.raises(ValueError, match=rf"^env.params.{field} = .*: must be "):
            envs_mjx.make(env_name, **{field: value})


def test_env_setting_errors_reach_the_cli_as_one_line(tmp_path):
    result = call("train", "experiments/panda_reach.toml", "--set", "env.params.tolerance_m=-1",
                  "--out", str(tmp_path / "run"), "--no-progress")
    assert_one_line(result, 2, "env.params.tolerance_m = -1: must be > 0")
    assert not (tmp_path / "run").exists()


BAD_EVAL_ARGS = [
    (("--seed", "99999999999999999999"), "--seed"),
    (("--episodes", "100000000"), "episodes = 100000000"),
    (("--episodes", "0"), "--episodes"),
]


@pytest.mark.parametrize(("args", "word"), BAD_EVAL_ARGS, ids=[" ".join(a) for a, _ in BAD_EVAL_ARGS])
def test_bad_eval_arguments_are_one_line_exit_2(good_run, args, word):
    assert_one_line(call("eval", str(good_run), *args), 2, word)


# ---- configs by name, --version --------------------------------------------------------------


def test_a_config_is_found_by_name_in_experiments(monkeypatch, tmp_path):
    monkeypatch.chdir(REPO)
    # cartpole_dqn resolves to experiments/cartpole_dqn.toml: its own error is the range, not the path.
    assert_one_line(call("train", "cartpole_dqn", "--set", "train.num_envs=0", "--out", str(tmp_path / "r")), 2,
                    "train.num_envs = 0")
    line = assert_one_line(call("train", "no_such_experiment", "--out", str(tmp_path / "r")), 2,
                           "'no_such_experiment' not found", "cartpole_dqn", "panda_reach")
    assert "site-packages" not in line


def test_the_default_config_is_relative_to_the_current_directory(monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    assert cli.DEFAULT_EXPERIMENT == Path("experiments/panda_reach.toml")
    assert_one_line(call("train", "--out", str(tmp_path / "r")), 2, "not found", "no experiments/ folder")
    assert not (tmp_path / "r").exists()


def test_version_prints_one_line_and_exits_0(proc_env):
    result = run_cli(proc_env, "--version", timeout=60)
    assert result.rc == 0 and result.stdout.startswith("jaxrl-robots ") and len(result.stdout.splitlines()) == 1


# The command's own process (`cli.console_main`), probed from a script: an object freed only by the
# interpreter's teardown says whether the teardown ran; a buffered logging record, released only by
# logging.shutdown, says whether the exit handlers ran.
TEARDOWN_PROBE = """
import logging, logging.handlers, os, sys
from jaxrl_robots import cli

class Teardown:
    def __del__(self, write=os.write):  # bound now: the teardown clears the module's names first
        write(2, b"teardown ran\\n")

kept = Teardown()
logging.getLogger("probe").addHandler(logging.handlers.MemoryHandler(100, target=logging.StreamHandler(sys.stderr)))
logging.getLogger("probe").warning("logging flushed")
sys.argv = ["jaxrl-robots", *sys.argv[1:]]
cli.console_main()
"""


@pytest.mark.parametrize("entry", ["console_main", "main"])
def test_the_command_ends_after_the_exit_handlers_without_the_interpreters_teardown(proc_env, tmp_path, entry):
    script = TEARDOWN_PROBE if entry == "console_main" else TEARDOWN_PROBE.replace(
        "cli.console_main()", "sys.exit(cli.main())")
    done = subprocess.run([sys.executable, "-c", script, "eval", str(tmp_path / "no_such_run")], cwd=REPO,
                          env=proc_env, capture_output=True, text=True, timeout=120)
    result = SimpleNamespace(rc=done.returncode, stdout=done.stdout,
                             stderr=done.stderr.replace("logging flushed\n", "").replace("teardown ran\n", ""))
    assert_one_line(result, 2, "is not a run directory")
    assert "logging flushed" in done.stderr
    # `main` returns to an interpreter that then tears down; the command skips that.
    assert ("teardown ran" in done.stderr) == (entry == "main")


# ---- export for every agent kind; non-finite policies refused --------------------------------

# Per kind: the env and the config sections' changes.
EXPORT_KINDS = {
    "dqn": ("cartpole", {"agent": {"hidden": [16]}}),
    "ddpg": ("pendulum", {"agent": {"algo": "ddpg", "hidden": [16, 16]}}),
    "td3": ("pendulum", {"agent": {"algo": "td3", "hidden": [16, 16]}}),
    "d4pg": ("pendulum", {"agent": {"algo": "d4pg", "hidden": [16, 16]}}),
    "branched": ("pendulum", {"agent": {"algo": "ddpg", "hidden": [16, 16]}, "ddpg": {"actor_branch_layer": 1}}),
    "layer-norm-actor": ("pendulum", {"agent": {"algo": "td3", "hidden": [16, 16]},
                                      "ddpg": {"actor_layer_norm": True}}),
}


def policy_dir(path: Path, env_name: str, sections: dict, poison: bool = False) -> Path:
    """A run directory as `run.train` leaves it for export and eval (config.toml, policy.npz), with
    initial params (or, with `poison`, a NaN in them); `sections`: the config's changes per section."""
    cfg = config.replace(config.load(), env={"name": env_name}, **sections)
    path.mkdir(parents=True)
    (path / run.CONFIG_FILE).write_text(run.dump_toml(cfg))
    trainer, _ = run.build(cfg)
    params = getattr(trainer.agent.init(jax.random.key(3)), trainer.agent.policy_field)
    if poison:
        leaves, treedef = jax.tree.flatten(params)
        leaves[0] = leaves[0].at[(0,) * leaves[0].ndim].set(np.nan)
        params = jax.tree.unflatten(treedef, leaves)
    checkpoint.save(path / run.POLICY_FILE, params, meta={"env": env_name, "algo": cfg.agent.algo})
    return path


@pytest.mark.parametrize("kind", list(EXPORT_KINDS))
def test_export_works_for_every_agent_kind_and_prints_its_parity(tmp_path, kind):
    env_name, sections = EXPORT_KINDS[kind]
    out = tmp_path / "policy.npz"
    result = call("export", str(policy_dir(tmp_path / "run", env_name, sections)), "--out", str(out))
    assert result.rc == 0, result.stderr
    printed = json.loads(result.stdout)
    error_name = "max_abs_q_error" if kind == "dqn" else "max_abs_action_error"
    assert 0 <= printed[error_name] < 1e-4, printed
    policy = Policy.load(out)
    obs = np.zeros(policy.obs_dim, np.float32)
    assert np.all(np.isfinite(policy.act(obs)))
    obs[0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        policy.act(obs)
    with pytest.raises(ValueError, match="non-finite"):
        policy.act(np.stack([np.zeros(policy.obs_dim, np.float32), obs]))


@pytest.mark.parametrize("command", ["eval", "export"])
def test_eval_and_export_refuse_non_finite_params_with_exit_3(tmp_path, command):
    run_dir = policy_dir(tmp_path / "run", "pendulum", {"agent": {"algo": "ddpg", "hidden": [16]}}, poison=True)
    args = ("--out", str(tmp_path / "p.npz")) if command == "export" else ()
    assert_one_line(call(command, str(run_dir), *args), 3, "non-finite params")
    assert not (tmp_path / "p.npz").exists()


def test_the_runtime_refuses_a_file_with_non_finite_weights(tmp_path):
    out = tmp_path / "policy.npz"
    run_dir = policy_dir(tmp_path / "run", "cartpole", {"agent": {"hidden": [8]}})
    assert call("export", str(run_dir), "--out", str(out)).rc == 0
    with np.load(out) as data:
        arrays = {name: data[name] for name in data.files}
    arrays["layer0/w"] = arrays["layer0/w"].copy()
    arrays["layer0/w"][0, 0] = np.inf
    bad = tmp_path / "bad.npz"
    np.savez(bad, **arrays)
    with pytest.raises(PolicyFileError, match="non-finite weights .* layer0/w"):
        Policy.load(bad)


# ---- the non-finite guard ----------------------------------------------------------------------


def test_nan_injected_into_params_stops_with_exit_3_and_keeps_the_good_files(tmp_path, tiny_toml, monkeypatch):
    compile_steps = run.compile_steps

    def poisoned(trainer, template, shard_envs):
        programs = compile_steps(trainer, template, shard_envs)
        calls = []

        def run_iterations(state, hparams):
            state, sums, key_eval = programs.run_iterations(state, hparams)
            calls.append(1)
            if len(calls) == 2:  # the second chunk's params go NaN
                params = jax.tree.map(lambda x: x * np.nan, state.agent.params)
                state = dataclasses.replace(state, agent=dataclasses.replace(state.agent, params=params))
            return state, sums, key_eval

        run_iterations.lower = programs.run_iterations.lower  # what `run.warm_up` compiles
        return dataclasses.replace(programs, run_iterations=run_iterations)

    monkeypatch.setattr(run, "compile_steps", poisoned)
    run_dir = tmp_path / "run"
    result = call("train", str(tiny_toml), "--out", str(run_dir), "--no-progress")
    line = assert_one_line(result, 3, "non-finite params", "chunk 1", "env steps 400-800", "of chunk 0")
    assert checkpoint.read_meta(run_dir / run.CHECKPOINT_FILE)["chunk"] == 0
    assert checkpoint.read_meta(run_dir / run.POLICY_FILE)["chunk"] == 0
    cfg, trainer, agent_state = run.load_policy(run_dir)  # refuses non-finite params: these are finite
    assert [r["chunk"] for r in run.read_metrics(run_dir)] == [0]
    assert json.loads((run_dir / run.SUMMARY_FILE).read_text())["error"] in line
    assert leftover_tmp(run_dir) == []


DIVERGING = ("agent.lr=1e30", 'agent.loss="mse"', "agent.max_grad_norm=0")


def test_a_good_run_resumed_with_a_diverging_lr_keeps_its_checkpoint_and_policy_bytes(tmp_path, good_run):
    run_dir = half_done_copy(good_run, tmp_path / "run")
    cfg = run.load_run_config(run_dir)
    cfg = config.replace(cfg, agent={"lr": 1e30, "loss": "mse", "max_grad_norm": 0.0})
    (run_dir / run.CONFIG_FILE).write_text(run.dump_toml(cfg))
    before = {name: (run_dir / name).read_bytes() for name in (run.CHECKPOINT_FILE, run.POLICY_FILE)}
    assert_one_line(call("train", "--resume", str(run_dir), "--no-progress"), 3, "non-finite", "chunk 2",
                    "kept checkpoint.npz and policy.npz of chunk 1")
    assert {name: (run_dir / name).read_bytes() for name in before} == before
    assert "non-finite" in json.loads((run_dir / run.SUMMARY_FILE).read_text())["error"]


def test_the_issue_divergence_command_exits_3_in_a_process(tmp_path, tiny_toml, proc_env):
    run_dir = tmp_path / "run"
    sets = [a for o in DIVERGING for a in ("--set", o)]
    result = run_cli(proc_env, "train", str(tiny_toml), *sets, "--out", str(run_dir), "--no-progress", "--eval")
    assert_one_line(result, 3, "non-finite", "chunk 0", "nothing kept")
    assert not (run_dir / run.CHECKPOINT_FILE).exists() and not (run_dir / run.POLICY_FILE).exists()
    assert "non-finite" in json.loads((run_dir / run.SUMMARY_FILE).read_text())["error"]


# ---- I/O faults: exit 4, no .tmp, the previous checkpoint intact --------------------------------

def _under_a_file(tmp_path: Path) -> Path:
    (tmp_path / "a_file").write_text("")
    return tmp_path / "a_file" / "run"


UNUSABLE_OUT = {
    "under-a-file": (_under_a_file, "Not a directory"),
    "proc": (lambda tmp_path: Path("/proc/jaxrl-robots-test/run"), "No such file or directory"),
    "read-only-sysfs": (lambda tmp_path: Path("/sys/jaxrl-robots-test"), "/sys/jaxrl-robots-test"),  # root too
}


@pytest.mark.parametrize("case", list(UNUSABLE_OUT))
def test_an_unusable_out_is_one_line_exit_4(tmp_path, tiny_toml, case):
    make_path, word = UNUSABLE_OUT[case]
    out = make_path(tmp_path)
    assert_one_line(call("train", str(tiny_toml), "--out", str(out), "--no-progress"), 4, "cannot write", word)
    assert not out.exists()
    assert leftover_tmp(tmp_path) == []


def test_a_failing_checkpoint_write_exits_4_and_keeps_the_previous_checkpoint(tmp_path, tiny_toml, monkeypatch):
    savez = np.savez
    calls = []

    def full_disk(file, **arrays):
        calls.append(getattr(file, "name", file))
        if len(calls) == 3:  # chunk 1's checkpoint.npz (each chunk: checkpoint, then policy)
            file.write(b"partial")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(file.name))
        return savez(file, **arrays)

    monkeypatch.setattr(np, "savez", full_disk)
    run_dir = tmp_path / "run"
    assert_one_line(call("train", str(tiny_toml), "--out", str(run_dir), "--no-progress"), 4, "No space left",
                    "checkpoint.npz.tmp")
    assert str(calls[2]).endswith("checkpoint.npz.tmp")
    assert leftover_tmp(run_dir) == []
    assert checkpoint.read_meta(run_dir / run.CHECKPOINT_FILE)["chunk"] == 0
    cfg = run.load_run_config(run_dir)
    trainer, hparams = run.build(cfg)
    state = checkpoint.load(run_dir / run.CHECKPOINT_FILE, run.state_template(trainer, hparams))
    assert int(state.iteration) == cfg.train.chunk_iterations


def test_checkpoint_save_fsyncs_the_directory_after_the_rename(tmp_path, monkeypatch):
    synced = []
    fsync = os.fsync

    def record(fd):
        synced.append(os.path.isdir(f"/proc/self/fd/{fd}"))
        fsync(fd)

    monkeypatch.setattr(os, "fsync", record)
    checkpoint.save(tmp_path / "c.npz", {"x": np.zeros(3)})
    assert synced == [False, True]  # the file's data, then the folder's entry


# ---- resume: torn metrics line, a folder with no finished chunk --------------------------------


def test_resume_tolerates_a_torn_last_metrics_line(tmp_path, good_run):
    run_dir = half_done_copy(good_run, tmp_path / "run")
    with open(run_dir / run.METRICS_FILE, "a") as f:
        f.write('{"chunk": 2, "env_st')  # a kill mid-append
    result = call("train", "--resume", str(run_dir), "--no-progress")
    assert result.rc == 0, result.stderr
    assert [r["chunk"] for r in run.read_metrics(run_dir)] == [0, 1, 2, 3]


def test_a_corrupt_metrics_line_before_the_last_is_refused(tmp_path, good_run):
    run_dir = half_done_copy(good_run, tmp_path / "run")
    rows = (run_dir / run.METRICS_FILE).read_text().splitlines()
    (run_dir / run.METRICS_FILE).write_text("{broken\n" + "\n".join(rows[1:]) + "\n")
    assert_one_line(call("train", "--resume", str(run_dir), "--no-progress"), 2, "metrics.jsonl", "line 1")


def test_a_folder_without_a_finished_chunk_resumes_from_the_beginning(tmp_path, tiny_toml, good_run):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    shutil.copy(good_run / run.CONFIG_FILE, run_dir / run.CONFIG_FILE)  # as a SIGKILL in chunk 0 leaves it
    result = call("train", "--resume", str(run_dir), "--no-progress")
    assert result.rc == 0, result.stderr
    assert_bitwise_equal(final_files(run_dir), final_files(good_run))


# ---- output contract -------------------------------------------------------------------------


def test_train_eval_prints_one_json_document_and_a_plain_line(tmp_path, tiny_toml, proc_env):
    run_dir = tmp_path / "run"
    result = run_cli(proc_env, "train", str(tiny_toml), "--out", str(run_dir), "--no-progress", "--eval")
    assert result.rc == 0, result.stderr
    document = json.loads(result.stdout)  # exactly one document: json.loads refuses two
    assert set(document) == {"run_dir", "summary", "eval"} and document["run_dir"] == str(run_dir)
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert lines[0] == f"{START_LINE}cartpole in {run_dir}"
    episodes = int(document["eval"]["episodes"])
    assert lines[-1].startswith("jaxrl-robots: cartpole: greedy success ") and f"/{episodes} on held-out" in lines[-1]
    assert lines[-1].endswith(f"run in {run_dir}")


def test_an_mjx_env_prints_nothing_on_stdout(proc_env):
    code = "import envs_mjx; envs_mjx.make('balancer'); envs_mjx.make('spherical')"
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=proc_env, capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout == ""


# ---- signals and kills -------------------------------------------------------------------------


def spawn(proc_env, *args: str) -> subprocess.Popen:
    return subprocess.Popen(cli_argv(*args), cwd=REPO, env=proc_env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def wait_for_start_line(proc: subprocess.Popen, timeout: float = 120) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if line.startswith(START_LINE):
            return
        assert line or proc.poll() is None, proc.communicate()
    raise AssertionError("no start line")


@pytest.mark.parametrize(("signum", "rc"), [(signal.SIGTERM, 143), (signal.SIGINT, 130)], ids=["SIGTERM", "SIGINT"])
def test_a_signal_during_compile_and_init_is_one_line_and_leaves_no_folder(tmp_path, tiny_toml, proc_env,
                                                                           signum, rc):
    run_dir = tmp_path / "run"
    # A run config not compiled before in this module, so the signal lands in its compile or init.
    proc = spawn(proc_env, "train", str(tiny_toml), "--out", str(run_dir), "--no-progress", "--set",
                 f"agent.hidden=[{7 + rc % 5}]")
    try:
        wait_for_start_line(proc)
        proc.send_signal(signum)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        proc.kill()
    result = SimpleNamespace(rc=proc.returncode, stdout=stdout, stderr=stderr)
    assert_one_line(result, rc, "interrupted before the first chunk finished; removed")
    assert not run_dir.exists()


def wait_until_caught(proc: subprocess.Popen, signum: int, timeout: float = 60) -> None:
    """Until `proc` has a handler of its own for `signum` (its SigCgt mask in /proc)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with open(f"/proc/{proc.pid}/status") as status:
            caught = next(int(line.split()[1], 16) for line in status if line.startswith("SigCgt:"))
        if caught >> (signum - 1) & 1:
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.001)
    raise AssertionError(f"no handler for signal {signum}")


def test_sigint_while_the_modules_load_is_one_line(tmp_path, tiny_toml, proc_env):
    proc = spawn(proc_env, "train", str(tiny_toml), "--out", str(tmp_path / "run"), "--no-progress")
    # The CLI's handlers are in (python's own catches SIGINT, not SIGTERM), jax is still importing.
    wait_until_caught(proc, signal.SIGTERM)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert_one_line(SimpleNamespace(rc=proc.returncode, stdout=stdout, stderr=stderr), 130, "interrupted")
    assert not (tmp_path / "run").exists()


def final_files(run_dir: Path) -> tuple[object, object]:
    trainer, hparams = run.build(run.load_run_config(run_dir))
    state = checkpoint.load(run_dir / run.CHECKPOINT_FILE, run.state_template(trainer, hparams))
    policy = checkpoint.load(run_dir / run.POLICY_FILE, run.policy_template(trainer))
    return state, policy


def assert_bitwise_equal(a, b):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        if jax.numpy.issubdtype(x.dtype, jax.dtypes.prng_key):
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def rows_without_timing(run_dir: Path) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in TIMING_FIELDS} for r in run.read_metrics(run_dir)]


def metrics_rows(run_dir: Path) -> int:
    path = run_dir / run.METRICS_FILE
    return path.read_text().count("\n") if path.is_file() else 0


def freeze(proc: subprocess.Popen) -> None:
    """SIGSTOP `proc` and wait until every thread of it has stopped: its files then hold still, and
    what they show is where a SIGKILL sent now lands."""
    proc.send_signal(signal.SIGSTOP)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        states = []
        for task in Path(f"/proc/{proc.pid}/task").iterdir():
            with contextlib.suppress(FileNotFoundError, ProcessLookupError):  # a thread that just ended
                states.append((task / "stat").read_text().rsplit(")", 1)[1].split()[0])
        if all(state in "tTZX" for state in states):
            return
        time.sleep(0.0005)
    raise AssertionError("the process did not stop")


@dataclasses.dataclass(frozen=True)
class Look:
    """One look at a training process: seconds since it was spawned, its stderr so far, the names in
    its run directory, each .tmp file there with its inode, mtime and size, and the rows of
    metrics.jsonl."""

    elapsed: float
    stderr: str
    files: frozenset
    tmp: frozenset
    rows: int


def look(run_dir: Path, stderr_file: Path, spawned: float) -> Look:
    files, tmp = set(), set()
    for path in run_dir.iterdir() if run_dir.is_dir() else ():
        files.add(path.name)
        if path.name.endswith(".tmp"):
            with contextlib.suppress(FileNotFoundError):  # renamed in between
                stat = path.stat()
                tmp.add((path.name, stat.st_ino, stat.st_mtime_ns, stat.st_size))
    return Look(time.monotonic() - spawned, stderr_file.read_text(), frozenset(files), frozenset(tmp),
                metrics_rows(run_dir))


def in_writing(seen: Look, first: Look) -> set[str]:
    """The .tmp files this process is writing: not those an earlier kill left, as they were when it started."""
    return {entry[0] for entry in seen.tmp - first.tmp}


CHECKPOINT_TMP = run.CHECKPOINT_FILE + ".tmp"
POLICY_TMP = run.POLICY_FILE + ".tmp"


def run_phases(seen: Look, first: Look, run_dir: Path) -> set[str]:
    """Where a frozen process is in its run, from what it printed and the files it has written."""
    if START_LINE not in seen.stderr:
        return {"before the start line"}  # the imports, the build, the checks of the input
    if COMPILE_LINE not in seen.stderr:
        return {"compiling or initialising"}  # or loading the checkpoint
    phases = set()
    has_checkpoint = run.CHECKPOINT_FILE in seen.files
    if CHECKPOINT_TMP in in_writing(seen, first):
        phases.add("replacing checkpoint.npz" if has_checkpoint else "writing the first checkpoint.npz")
    if POLICY_TMP in in_writing(seen, first):
        phases.add("writing policy.npz")
    kept = checkpoint.read_meta(run_dir / run.CHECKPOINT_FILE)["chunk"] if has_checkpoint else -1
    if seen.rows > kept + 1:  # appended while the chunk's checkpoint is still being written
        phases.add("a metrics row ahead of checkpoint.npz" if has_checkpoint else "chunk 0's row, no checkpoint")
    return phases or {"computing a chunk"}


def spawn_mode(run_dir: Path) -> str:
    """How the next process of the chain starts: a fresh run, or a resume of the folder as it is."""
    if not (run_dir / run.CONFIG_FILE).is_file():
        return "fresh"
    return "resumed from a checkpoint" if (run_dir / run.CHECKPOINT_FILE).is_file() else "resumed afresh"


def after(seconds: float):
    return lambda seen, first, previous: seen.elapsed >= seconds


def printed(line: str):
    return lambda seen, first, previous: line in seen.stderr


def own_chunks(count: int):
    return lambda seen, first, previous: COMPILE_LINE in seen.stderr and seen.rows >= first.rows + count


def writing(name: str):
    return lambda seen, first, previous: name in in_writing(seen, first)


# How a process of the kill chain starts (`spawn_mode`).
FRESH, AFRESH, FROM_CHECKPOINT = ("fresh",), ("resumed afresh",), ("resumed from a checkpoint",)
RESUMED = AFRESH + FROM_CHECKPOINT
# The kill chain: per kill, the modes its process may start in, the phase of the run to kill it in,
# when to freeze it and look (given this look, the first and the previous one), whether the phase
# comes again later in the process (a look that finds the process elsewhere then thaws it to wait
# for the next time), and whether the kill must land in its phase. A frozen process is killed where
# it was found: in the phase, or, for a phase that does not come again, wherever it got to (and a
# required phase is tried in another process while the folder allows one of its modes). A kill is
# skipped where an earlier one landed in its phase and mode. In order: the folder absent, then
# config.toml alone (a resume from the beginning), then a checkpoint on disk; each kill leaves the
# next process the folder to resume.
KILL_PLAN = (
    (FRESH, "before the start line", after(0.25), False, True),
    (FRESH, "compiling or initialising", printed(START_LINE), False, True),
    (AFRESH, "computing a chunk", printed(COMPILE_LINE), True, True),
    # A window of milliseconds, once in a run (chunk 0's row may land in it, ahead of the checkpoint):
    # tried, not required.
    (AFRESH, "writing the first checkpoint.npz",
     lambda seen, first, previous: CHECKPOINT_TMP in in_writing(seen, first) or seen.rows > first.rows, False,
     False),
    (RESUMED, "replacing checkpoint.npz", writing(CHECKPOINT_TMP), True, True),
    (FROM_CHECKPOINT, "before the start line", after(0.25), False, True),
    (FROM_CHECKPOINT, "compiling or initialising", printed(START_LINE), False, True),
    (FROM_CHECKPOINT, "computing a chunk", own_chunks(2), True, True),
    # The tiny run's policy.npz is written in microseconds, by the same atomic `checkpoint.save` as
    # checkpoint.npz, whose replacement (megabytes, a window of milliseconds) is required above: on a
    # loaded machine the looks can miss it in every chunk, so tried, not required.
    (RESUMED, "writing policy.npz", writing(POLICY_TMP), True, False),
    (RESUMED, "a metrics row ahead of checkpoint.npz", lambda seen, first, previous: seen.rows > previous.rows, True,
     True),
)
TRIES = 3  # processes per required kill, while it misses its phase and the folder still allows its mode
MAX_OWN_ROWS = 4  # a process is killed after at most this many chunks of its own, its phase found or not
KILL_CHUNKS = 32  # chunks of the kill chain's run: more than all its processes together run


def kill_in_phase(proc: subprocess.Popen, run_dir: Path, stderr_file: Path, spawned: float, phase: str, when,
                  recurs: bool) -> tuple[set[str], Look]:
    """Freeze `proc` once `when` holds; SIGKILL it if it is in `phase` (or `phase` does not come
    again, or it ran MAX_OWN_ROWS chunks of its own), else thaw it and wait for the next time.
    Returns the phases the kill landed in and the last look."""
    first = previous = look(run_dir, stderr_file, spawned)
    deadline = time.monotonic() + 120
    while True:
        assert proc.poll() is None, ("the run ended before its kill", phase, stderr_file.read_text())
        assert time.monotonic() < deadline, ("no kill within 120 s", phase, stderr_file.read_text())
        seen = look(run_dir, stderr_file, spawned)
        late = seen.rows >= first.rows + MAX_OWN_ROWS
        if when(seen, first, previous) or late:
            freeze(proc)
            seen = look(run_dir, stderr_file, spawned)
            landed = run_phases(seen, first, run_dir)
            if phase in landed or not recurs or late or proc.poll() is not None:
                proc.kill()
                proc.wait()
                return landed, seen
            proc.send_signal(signal.SIGCONT)
        previous = seen
        time.sleep(0.002)  # short against the write of a checkpoint (megabytes, fsynced)


def test_sigkill_in_every_phase_of_a_run_resumes_to_the_uninterrupted_run_bitwise(tmp_path, tiny_toml, proc_env):
    # The tiny run's programs (its chunk), so that every process of the chain loads them from the cache.
    sets = ("--set", f"train.total_env_steps={KILL_CHUNKS * config.load(tiny_toml).train.chunk_env_steps}")
    reference = tmp_path / "reference"
    result = call("train", str(tiny_toml), *sets, "--out", str(reference), "--no-progress")  # into the cache
    assert result.rc == 0, result.stderr
    num_chunks = len(run.read_metrics(reference))
    assert num_chunks == KILL_CHUNKS

    run_dir = tmp_path / "killed"
    fresh = ("train", str(tiny_toml), *sets, "--out", str(run_dir), "--no-progress")
    kills = []  # (mode, phases, metrics rows) of every kill
    landed = lambda modes, phase: any(m in modes and phase in phases for m, phases, _ in kills)  # noqa: E731
    compile_lines = []  # of every process that got past its compile
    for modes, phase, when, recurs, required in KILL_PLAN:
        for _ in range(TRIES if required else 1):
            mode = spawn_mode(run_dir)
            if landed(modes, phase) or mode not in modes:
                break
            stderr_file = tmp_path / f"kill_{len(kills)}.stderr"
            with open(stderr_file, "w") as err:
                proc = subprocess.Popen(cli_argv(*(fresh if mode == "fresh" else
                                                   ("train", "--resume", str(run_dir), "--no-progress"))),
                                        cwd=REPO, env=proc_env, stdout=subprocess.DEVNULL, stderr=err, text=True)
            spawned = time.monotonic()
            try:
                phases, seen = kill_in_phase(proc, run_dir, stderr_file, spawned, phase, when, recurs)
            finally:
                proc.kill()
                proc.wait()
            assert proc.returncode == -signal.SIGKILL, ("the run ended before its kill", mode, phase, seen.stderr)
            compile_lines += [line for line in seen.stderr.splitlines() if line.startswith(COMPILE_LINE)]
            kills.append((mode, sorted(phases), seen.rows))
    missed = [(modes, phase) for modes, phase, _, _, required in KILL_PLAN if required and not landed(modes, phase)]
    assert not missed, (missed, kills)
    assert len(run.read_metrics(run_dir)) < num_chunks, "the kills came too late to land inside the run"
    last = ("train", "--resume", str(run_dir), "--no-progress") if (run_dir / run.CONFIG_FILE).is_file() else fresh
    result = run_cli(proc_env, *last)
    assert result.rc == 0, result.stderr
    # Every process loads the reference run's programs from the cache instead of compiling them.
    compile_lines += [line for line in result.stderr.splitlines() if line.startswith(COMPILE_LINE)]
    past_compile = [k for k in kills if not {"before the start line", "compiling or initialising"} & set(k[1])]
    assert len(compile_lines) == len(past_compile) + 1, (compile_lines, kills)
    for line in compile_lines:
        assert re.search(r"compiled (\d+) programs in [\d.]+ s \(\1 from the cache\)$", line), line
    assert_bitwise_equal(final_files(run_dir), final_files(reference))
    assert rows_without_timing(run_dir) == rows_without_timing(reference)  # nothing lost, nothing twice
    assert len(rows_without_timing(run_dir)) == num_chunks
    assert leftover_tmp(run_dir) == []


def test_a_second_process_on_a_run_directory_exits_at_once(tmp_path, tiny_toml, proc_env):
    run_dir = tmp_path / "run"
    # Long enough to still be running while the second process starts and stops.
    first = spawn(proc_env, "train", str(tiny_toml), "--set", "train.total_env_steps=400000", "--out", str(run_dir),
                  "--no-progress")
    try:
        deadline = time.monotonic() + 120
        while not (run_dir / run.CHECKPOINT_FILE).exists():
            assert first.poll() is None and time.monotonic() < deadline, first.communicate()
            time.sleep(0.01)
        second = run_cli(proc_env, "train", "--resume", str(run_dir), "--no-progress", timeout=60)
        assert first.poll() is None, "the first run ended before the second tried"
        first.send_signal(signal.SIGTERM)
        _, stderr = first.communicate(timeout=60)
    finally:
        first.kill()
    assert_one_line(second, 2, "in use by another jaxrl-robots process")
    assert first.returncode == 143 and message_lines(stderr) == [f"jaxrl-robots: interrupted; checkpoint written "
                                                                  f"to {run_dir}"], stderr
    rows = [r["chunk"] for r in run.read_metrics(run_dir)]
    assert rows == list(range(len(rows)))  # no row twice: the second process wrote none
    assert checkpoint.read_meta(run_dir / run.CHECKPOINT_FILE)["chunk"] == rows[-1]


# ---- sweeps resume ---------------------------------------------------------------------------

# The SIGTERM is sent while the sweep is frozen (SIGSTOP) at its first checkpoint, so that it stops at
# the next chunk boundary however fast the sweep runs on; SWEEP_CHUNKS leaves room for the chunks it
# may finish before this process, on a loaded machine, sees that checkpoint.
SWEEP_CHUNKS = 24
SWEEP_ARGS = ("--seeds", "2", "--grid", "agent.lr=0.001,0.003", "--set",
              f"train.total_env_steps={400 * SWEEP_CHUNKS}", "--no-progress")


def sweep_outputs(out: Path) -> tuple[dict, list]:
    """metrics.json's per-chunk metrics and every member's policy params."""
    metrics = json.loads((out / "metrics.json").read_text())
    params = []
    for member_dir in sorted((out / "members").iterdir(), key=lambda p: int(p.name)):
        trainer, _ = run.build(run.load_run_config(member_dir))
        params.append(checkpoint.load(member_dir / run.POLICY_FILE, run.policy_template(trainer)))
    return metrics, params


def test_a_sweep_stopped_by_sigterm_resumes_to_the_uninterrupted_sweep_bitwise(tmp_path, tiny_toml, proc_env):
    whole = tmp_path / "whole"
    result = call("sweep", str(tiny_toml), *SWEEP_ARGS, "--out", str(whole))  # in-process, into the cache
    assert result.rc == 0, result.stderr
    stopped = tmp_path / "stopped"
    proc = spawn(proc_env, "sweep", str(tiny_toml), *SWEEP_ARGS, "--out", str(stopped))
    saved = stopped / "sweep_checkpoint.npz"
    try:
        deadline = time.monotonic() + 120
        while not (saved.exists() or saved.with_name(saved.name + ".tmp").exists()):  # the first one, or in writing
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.001)
        freeze(proc)
        at_freeze = checkpoint.read_meta(saved)["chunks_done"] if saved.exists() else 0
        assert at_freeze <= SWEEP_CHUNKS - 2, "the sweep ran to its last chunk before it was frozen"
        proc.send_signal(signal.SIGTERM)  # pending until the process runs on
        proc.send_signal(signal.SIGCONT)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert_one_line(SimpleNamespace(rc=proc.returncode, stdout=stdout, stderr=stderr), 143,
                    f"jaxrl-robots sweep --resume {stopped}")
    done = checkpoint.read_meta(saved)["chunks_done"]
    assert 1 <= done < SWEEP_CHUNKS
    assert at_freeze <= done <= at_freeze + 1  # stopped at the first chunk boundary after the signal
    assert_one_line(call("sweep", "--resume", str(stopped), "--seeds", "3"), 2, "--resume")
    resumed = call("sweep", "--resume", str(stopped))  # from the files alone: the sweep's process is gone
    assert resumed.rc == 0, resumed.stderr
    # The resumed carry is placed as a fresh one, so both programs are the uninterrupted sweep's.
    assert json.loads((stopped / "summary.json").read_text())["compile"]["cache_hits"] == 2
    assert {p.name for p in stopped.iterdir()} == {p.name for p in whole.iterdir()}  # checkpoint and spec gone
    (want_metrics, want_params), (got_metrics, got_params) = sweep_outputs(whole), sweep_outputs(stopped)
    assert got_metrics == want_metrics
    assert_bitwise_equal(got_params, want_params)
    assert_one_line(call("sweep", "--resume", str(stopped)), 2, "a finished sweep")
