"""The CLI's persistent compilation cache: where it lives (`cli.cache_dir`), that a second run of
the same config loads every program from it and a changed config compiles afresh, that
`--no-cache` and JAXRL_ROBOTS_CACHE_DIR=off write nothing, and what summary.json's `compile`
block reports. The runs that may hit the cache are fresh subprocesses (a cache hit needs a process
whose jit has not seen the program) on the CPU with a tiny cartpole config; the runs with the cache
off, which hit nothing, are the CLI in-process. Each way of naming the cache folder (the default,
--cache-dir, JAXRL_ROBOTS_CACHE_DIR) names the folder of one module fixture's runs, so that each
of those runs answers several tests.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import jax
import pytest

from jaxrl_robots import cli, run

from helpers import TINY_CARTPOLE_TOML, assert_one_line_error, call

REPO = Path(__file__).resolve().parent.parent
RUN_PROGRAMS = ["init", "run_iterations", "report", "finite_flags"]
SWEEP_PROGRAMS = ["init", "chunk"]


@pytest.fixture(scope="module")
def tiny_toml(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("exp") / "tiny.toml"
    path.write_text(TINY_CARTPOLE_TOML)
    return path


def clean_env(**extra: str) -> dict:
    """This process's environment on the CPU with no cache setting of ours or JAX's, plus `extra`."""
    env = dict(os.environ, JAX_PLATFORMS="cpu",
               PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    env.pop(cli.CACHE_ENV, None)
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    return {**env, **extra}


def run_cli(env: dict, *args: str) -> SimpleNamespace:
    done = subprocess.run([sys.executable, "-m", "jaxrl_robots.cli", *args], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return SimpleNamespace(stdout=done.stdout, stderr=done.stderr)


def train(env: dict, toml: Path, out: Path, *args: str) -> SimpleNamespace:
    """A `train` subprocess; its summary.json's `compile` block and its compile line on stderr."""
    return compile_record(run_cli(env, "train", str(toml), "--out", str(out), "--no-progress", *args), out)


def train_in_process(monkeypatch, env: dict, toml: Path, out: Path, *args: str) -> SimpleNamespace:
    """`train` as `train` does it, but the CLI in this process with `env` as its environment."""
    for name in set(os.environ) - set(env):
        monkeypatch.delenv(name)
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    result = call("train", str(toml), "--out", str(out), "--no-progress", *args)
    assert result.rc == 0, result.stderr
    return compile_record(result, out)


def compile_record(result: SimpleNamespace, out: Path) -> SimpleNamespace:
    """The `compile` block of a finished train's summary.json (also its stdout's) and its compile line."""
    lines = [line for line in result.stderr.splitlines() if line.startswith("jaxrl-robots: compiled ")]
    assert len(lines) == 1, result.stderr
    report = json.loads((out / run.SUMMARY_FILE).read_text())["compile"]
    assert json.loads(result.stdout)["compile"] == report
    return SimpleNamespace(compile=report, line=lines[0])


def hits(report: dict) -> dict[str, bool]:
    return {name: record["cache_hit"] for name, record in report["programs"].items()}


def entries(folder: Path) -> list[Path]:
    return sorted(p for p in folder.rglob("*") if p.is_file()) if folder.exists() else []


# ---- where the cache lives ------------------------------------------------------------------------


def args_of(*argv: str):
    return cli._parser().parse_args(["train", *argv])


def test_the_flags_come_before_the_env_var_and_the_env_var_before_jax_and_the_default(monkeypatch, tmp_path):
    monkeypatch.setenv(cli.CACHE_ENV, str(tmp_path / "env"))
    assert cli.cache_dir(args_of("--cache-dir", str(tmp_path / "flag"))) == str(tmp_path / "flag")
    assert cli.cache_dir(args_of("--no-cache")) is None
    assert cli.cache_dir(args_of()) == str(tmp_path / "env")
    for off in ("", "off", "OFF", " "):
        monkeypatch.setenv(cli.CACHE_ENV, off)
        assert cli.cache_dir(args_of()) is None
    monkeypatch.delenv(cli.CACHE_ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    previous = jax.config.jax_compilation_cache_dir
    try:
        jax.config.update("jax_compilation_cache_dir", str(tmp_path / "jax"))
        assert cli.cache_dir(args_of()) == str(tmp_path / "jax")
        jax.config.update("jax_compilation_cache_dir", None)
        assert cli.cache_dir(args_of()) == str(tmp_path / "xdg" / "jaxrl-robots" / "xla")
    finally:
        jax.config.update("jax_compilation_cache_dir", previous)


def test_the_default_is_under_home_where_xdg_cache_home_is_unset_or_relative(monkeypatch):
    for value in (None, "relative/cache"):
        if value is None:
            monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
        else:
            monkeypatch.setenv("XDG_CACHE_HOME", value)
        assert run.default_cache_dir() == Path.home() / ".cache" / "jaxrl-robots" / "xla"


def test_an_empty_cache_dir_flag_is_one_line_exit_2():
    assert_one_line_error(call("eval", "nowhere", "--cache-dir", ""), "--cache-dir", "--no-cache")


def test_importing_the_library_keeps_jax_s_cache_defaults():
    code = ("import jax, jaxrl_robots.run, jaxrl_robots.sweep, jaxrl_robots.cli; c = jax.config; "
            "print(c.jax_compilation_cache_dir, c.jax_persistent_cache_min_compile_time_secs, "
            "c.jax_persistent_cache_min_entry_size_bytes)")
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=clean_env(), capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["None", "1.0", "0"]


# ---- hits and misses ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def cold_and_warm(tmp_path_factory, tiny_toml) -> SimpleNamespace:
    """The tiny config trained in fresh processes into one cache folder, each naming it another
    way: cold at the default place ($XDG_CACHE_HOME/jaxrl-robots/xla, nothing else set), then warm
    with --cache-dir, then with a wider network through JAXRL_ROBOTS_CACHE_DIR. After the cold run,
    XDG_CACHE_HOME is another folder (`elsewhere`), so that only the flag or the variable can point
    a run at the cache; the later tests' runs keep that environment."""
    root = tmp_path_factory.mktemp("cache_runs")
    xdg, elsewhere = root / "xdg", root / "elsewhere"
    cache = xdg / "jaxrl-robots" / "xla"
    cold = train(clean_env(XDG_CACHE_HOME=str(xdg)), tiny_toml, root / "cold")
    written = entries(cache)
    env = clean_env(XDG_CACHE_HOME=str(elsewhere))
    warm = train(env, tiny_toml, root / "warm", "--cache-dir", str(cache))
    before_wider = entries(cache)
    wider = train({**env, cli.CACHE_ENV: str(cache)}, tiny_toml, root / "wider", "--set", "agent.hidden=[24]")
    return SimpleNamespace(root=root, xdg=xdg, elsewhere=elsewhere, cache=cache, env=env, cold=cold, warm=warm,
                           wider=wider, written=written, before_wider=before_wider, after_wider=entries(cache))


def test_a_cold_run_compiles_every_program_and_fills_the_cache(cold_and_warm):
    report = cold_and_warm.cold.compile
    assert list(report["programs"]) == RUN_PROGRAMS
    assert hits(report) == dict.fromkeys(RUN_PROGRAMS, False)
    assert report["cache_hits"] == 0 and report["cache_dir"] == str(cold_and_warm.cache)
    assert len(cold_and_warm.written) >= len(RUN_PROGRAMS)  # small programs are kept too
    for record in report["programs"].values():
        assert record["lower_s"] > 0 and record["compile_s"] > 0
    assert report["compile_s"] == pytest.approx(sum(r["compile_s"] for r in report["programs"].values()))
    assert 0 < report["wall_s"]
    assert cold_and_warm.cold.line.endswith(f"compiled {len(RUN_PROGRAMS)} programs in "
                                            f"{report['wall_s']:.1f} s (0 from the cache)")


def test_a_second_run_of_the_same_config_loads_every_program_from_the_cache(cold_and_warm):
    report = cold_and_warm.warm.compile
    assert hits(report) == dict.fromkeys(RUN_PROGRAMS, True)
    assert report["cache_hits"] == len(RUN_PROGRAMS)
    assert cold_and_warm.warm.line.endswith(f"({len(RUN_PROGRAMS)} from the cache)")


def test_a_changed_network_width_compiles_afresh(cold_and_warm):
    assert hits(cold_and_warm.wider.compile) == dict.fromkeys(RUN_PROGRAMS, False)


def test_a_changed_greedy_check_compiles_only_the_report_afresh(cold_and_warm, tiny_toml):
    changed = train(cold_and_warm.env, tiny_toml, cold_and_warm.root / "longer_check", "--cache-dir",
                    str(cold_and_warm.cache), "--set", "train.eval_episodes=2")
    assert hits(changed.compile) == {**dict.fromkeys(RUN_PROGRAMS, True), "report": False}


def test_resume_loads_the_chunk_programs_from_the_cache(cold_and_warm):
    run_dir = cold_and_warm.root / "resumed"
    shutil.copytree(cold_and_warm.root / "cold", run_dir)  # finished: the resume compiles, runs no chunk
    (run_dir / run.SUMMARY_FILE).unlink()
    train_args = ("train", "--resume", str(run_dir), "--no-progress", "--cache-dir", str(cold_and_warm.cache))
    report = json.loads(run_cli(cold_and_warm.env, *train_args).stdout)["compile"]
    assert hits(report) == dict.fromkeys(RUN_PROGRAMS[1:], True)  # no init on a resume


def test_no_cache_writes_nothing_and_says_so(tmp_path, tiny_toml, monkeypatch):
    cache = tmp_path / "cache"
    result = train_in_process(monkeypatch, clean_env(**{cli.CACHE_ENV: str(cache)}), tiny_toml, tmp_path / "run",
                              "--no-cache")
    assert entries(cache) == []
    assert result.compile["cache_dir"] is None and result.compile["cache_hits"] == 0
    assert result.line.endswith("(no compilation cache)")


def test_the_env_var_moves_the_cache_and_off_turns_it_off(cold_and_warm, tmp_path, tiny_toml, monkeypatch):
    # The wider run: JAXRL_ROBOTS_CACHE_DIR named the cache, XDG_CACHE_HOME another folder.
    assert cold_and_warm.wider.compile["cache_dir"] == str(cold_and_warm.cache)
    assert set(cold_and_warm.before_wider) < set(cold_and_warm.after_wider)  # its programs went there
    xdg = cold_and_warm.elsewhere  # where the default would write
    result = train_in_process(monkeypatch, clean_env(**{cli.CACHE_ENV: "off"}, XDG_CACHE_HOME=str(xdg)), tiny_toml,
                              tmp_path / "b")
    assert result.compile["cache_dir"] is None
    assert entries(xdg / "jaxrl-robots") == []  # (matplotlib keeps its font list in XDG_CACHE_HOME too)


def test_the_default_cache_is_under_xdg_cache_home(cold_and_warm):
    assert cold_and_warm.cold.compile["cache_dir"] == str(cold_and_warm.xdg / "jaxrl-robots" / "xla")
    assert entries(cold_and_warm.xdg / "jaxrl-robots" / "xla")


def test_eval_keeps_its_program_in_the_cache(cold_and_warm, tmp_path):
    cache = tmp_path / "cache"
    run_cli(cold_and_warm.env, "eval", str(cold_and_warm.root / "cold"), "--cache-dir", str(cache))
    assert entries(cache)


def test_a_second_sweep_loads_both_programs_from_the_cache(tmp_path, tiny_toml):
    cache = tmp_path / "cache"
    reports = []
    for name in ("cold", "warm"):
        result = run_cli(clean_env(), "sweep", str(tiny_toml), "--seeds", "2", "--out", str(tmp_path / name),
                         "--cache-dir", str(cache))
        reports.append(json.loads((tmp_path / name / "summary.json").read_text())["compile"])
        assert f"{reports[-1]['cache_hits']} of 2 programs from the cache" in result.stderr
    assert [hits(r) for r in reports] == [dict.fromkeys(SWEEP_PROGRAMS, False), dict.fromkeys(SWEEP_PROGRAMS, True)]
