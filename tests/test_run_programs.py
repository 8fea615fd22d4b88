"""The runner's chunk machinery: a chunk as two programs (`Trainer.run_iterations`, then
`Trainer.report`), `run.warm_up`, which compiles them in the background while `init` runs, and
`run.BackgroundWriter`, which writes a chunk's files while the next one computes.

A tiny cartpole config (8 envs, chunks of 400 steps). The module's programs go to a persistent
compilation cache of its own (`module_cache`), so that a test compiling a program another test
already compiled loads it instead. jax reports a backend compile for a program it loads from that
cache as for one it compiles, so every compile a run's own calls make still shows up in jax's
compile events: the cache makes a compile cheaper, never invisible.
"""

from __future__ import annotations

import functools
import json
import subprocess
import sys
import threading
import time

import jax
import numpy as np
import pytest
from jax import monitoring
from test_cli import assert_bitwise_equal

from jaxrl_robots import checkpoint, config, run

from helpers import TINY_CARTPOLE_TOML, forced_devices_env

BACKEND_COMPILE = "/jax/core/compile/backend_compile_duration"
_compiles: list[str] | None = None  # the backend compiles seen while a `count_compiles` block runs


def _listen(name: str, _duration: float, **_) -> None:
    if _compiles is not None and name == BACKEND_COMPILE:
        _compiles.append(name)


monitoring.register_event_duration_secs_listener(_listen)


class count_compiles:
    """`with count_compiles() as seen: ...`: `len(seen)` is the number of XLA compiles inside."""

    def __enter__(self) -> list[str]:
        global _compiles
        _compiles = []
        return _compiles

    def __exit__(self, *exc) -> None:
        global _compiles
        _compiles = None


@pytest.fixture(scope="module", autouse=True)
def module_cache(tmp_path_factory):
    """A persistent compilation cache in a fresh folder while this module runs (small programs kept
    too); JAX's previous settings are put back after. The tests start cold, so none passes only on a
    warm cache: whichever test first needs a program compiles it."""
    with run.compilation_cache_at(tmp_path_factory.mktemp("xla_cache")):
        yield


@pytest.fixture(scope="module")
def tiny_toml(tmp_path_factory):
    path = tmp_path_factory.mktemp("exp") / "tiny.toml"
    path.write_text(TINY_CARTPOLE_TOML)
    return path


@pytest.fixture
def tiny(tiny_toml):
    """A fresh trainer (its bound methods are new to jit's caches), its hparams and state template."""
    trainer, hparams = run.build(config.load(tiny_toml))
    return trainer, hparams, run.state_template(trainer, hparams)


def test_a_chunk_as_two_programs_is_run_chunk_bitwise(tiny):
    trainer, hparams, _ = tiny
    state = jax.jit(trainer.init)(jax.random.key(3), hparams)
    want_state, want_metrics = jax.jit(trainer.run_chunk)(state, hparams)
    got_state, sums, key_eval = jax.jit(trainer.run_iterations)(state, hparams)
    got_metrics = jax.jit(trainer.report)(got_state.agent, got_state.iteration, sums, key_eval)
    assert float(want_metrics["updates"]) > 0  # the chunk learned, so the params moved
    assert_bitwise_equal(got_state, want_state)
    assert got_metrics.keys() == want_metrics.keys()
    assert_bitwise_equal(got_metrics, want_metrics)


@pytest.mark.parametrize("cpus_for_parallel", [1, 10**6], ids=["side-by-side", "one-after-the-other"])
def test_warm_up_compiles_what_the_run_then_calls(tiny, monkeypatch, cpus_for_parallel):
    """After `warm_up`, the chunk's two calls and its finite check on the state `init` made compile
    nothing more."""
    monkeypatch.setattr(run, "PARALLEL_COMPILE_CPUS", cpus_for_parallel)
    trainer, hparams, template = tiny
    programs = run.compile_steps(trainer, template, shard_envs=False)
    warm = run.warm_up(programs, template, hparams).result()
    assert list(warm.programs) == ["run_iterations", "report", "finite_flags"]
    state = programs.init(jax.random.key(0), hparams)
    with count_compiles() as seen:
        state, sums, key_eval = programs.run_iterations(state, hparams)
        metrics = programs.report(state.agent, state.iteration, sums, key_eval)
        jax.block_until_ready((metrics, run._finite_flags(state.agent, sums["loss_sum"])))
    assert seen == []
    assert np.isfinite(float(metrics["eval_success_rate"]))
    with count_compiles() as seen:  # the check can fail: a program new to jit does compile
        jax.jit(lambda *args: trainer.report(*args))(state.agent, state.iteration, sums, key_eval)
    assert seen == [BACKEND_COMPILE]


def test_warm_up_compiles_run_iterations_while_the_other_programs_are_lowered(tiny, monkeypatch):
    """`report` is traced and lowered only once `run_iterations`, lowered first, has started to
    compile: its lowering is not on the way to the largest compile (with every program lowered
    first, the lowering of `report` waits below for a compile that never starts, and fails)."""
    trainer, hparams, template = tiny
    programs = run.compile_steps(trainer, template, shard_envs=False)
    names = {id(programs.run_iterations): "run_iterations", id(programs.report): "report",
             id(run._finite_flags): "finite_flags"}
    lowered_names, started = {}, threading.Event()
    real_lower, real_compile = run.timed_lower, run.timed_compile

    def lower(jitted, *args):
        name = names[id(jitted)]
        if name == "report":
            assert started.wait(timeout=30), "report was lowered before run_iterations started to compile"
        lowered, lower_s = real_lower(jitted, *args)
        lowered_names[id(lowered)] = name
        return lowered, lower_s

    def compile_(lowered, lower_s):
        if lowered_names[id(lowered)] == "run_iterations":
            started.set()
        return real_compile(lowered, lower_s)

    monkeypatch.setattr(run, "timed_lower", lower)
    monkeypatch.setattr(run, "timed_compile", compile_)
    warm = run.warm_up(programs, template, hparams).result()
    assert list(warm.programs) == ["run_iterations", "report", "finite_flags"]


SHARDED_WARM_UP = """
import json, sys
import jax
from jax import monitoring
from jaxrl_robots import config, run
seen = []
counting = [False]
monitoring.register_event_duration_secs_listener(
    lambda name, _d, **_: counting[0] and name == "/jax/core/compile/backend_compile_duration" and seen.append(name))
trainer, hparams = run.build(config.load(sys.argv[1], overrides=["train.shard_envs=true"]))
template = run.state_template(trainer, hparams)
programs = run.compile_steps(trainer, template, shard_envs=True)
run.warm_up(programs, template, hparams).result()
state = programs.init(jax.random.key(0), hparams)
counting[0] = True
state, sums, key_eval = programs.run_iterations(state, hparams)
jax.block_until_ready(programs.report(state.agent, state.iteration, sums, key_eval))
after_warm_up = len(seen)
jax.block_until_ready(jax.jit(lambda *a: trainer.report(*a))(state.agent, state.iteration, sums, key_eval))
print(json.dumps({"devices": jax.device_count(), "after_warm_up": after_warm_up, "control": len(seen) - after_warm_up}))
"""


def test_warm_up_compiles_what_a_sharded_run_then_calls(tiny_toml):
    """With train.shard_envs over 4 forced host devices, the layouts `warm_up` compiles for are the
    calls' own (the env states split, the rest replicated): nothing compiles again."""
    result = subprocess.run([sys.executable, "-c", SHARDED_WARM_UP, str(tiny_toml)], env=forced_devices_env(4),
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    counts = json.loads(result.stdout.strip().splitlines()[-1])
    assert counts == {"devices": 4, "after_warm_up": 0, "control": 1}


def test_warm_up_raises_what_compiling_raised(tiny):
    trainer, hparams, template = tiny

    def broken(*_):
        raise RuntimeError("no such program")

    programs = run.Programs(init=None, run_iterations=jax.jit(broken), report=None, shardings=None)
    with pytest.raises(RuntimeError, match="no such program"):
        run.warm_up(programs, template, hparams).result()


# ---- the chunk files' background writer ------------------------------------------------------


def test_background_writer_writes_in_order_one_chunk_at_a_time():
    log = []

    def write(name):
        log.append(("start", name))
        time.sleep(0.05)
        log.append(("end", name))

    writer = run.BackgroundWriter()
    for name in range(3):
        writer.submit(functools.partial(write, name))
        assert ("end", name - 1) in log or name == 0  # submit waited for the previous chunk's files
    writer.close()
    assert log == [(edge, name) for name in range(3) for edge in ("start", "end")]


def test_background_writer_reraises_a_failed_write():
    writer = run.BackgroundWriter()
    writer.submit(lambda: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        writer.submit(lambda: None)
    writer.close()


def test_a_failed_checkpoint_write_fails_the_run(tiny_toml, tmp_path, monkeypatch):
    def disk_full(*_, **__):
        raise OSError("No space left on device")

    monkeypatch.setattr(checkpoint, "save", disk_full)
    with pytest.raises(OSError, match="No space left"):
        run.train(config.load(tiny_toml), tmp_path / "run", progress=False)


def test_later_chunks_compile_nothing(tiny_toml, tmp_path):
    """A run of three chunks compiles what a run of one does: nothing recompiles between chunks
    (a program loaded from the module's cache counts as a compile too, so every compile shows). A
    first run compiles the process's shared programs too, so the two compared come after one."""
    seen = []
    for i, chunks in enumerate((1, 1, 3)):
        cfg = config.load(tiny_toml, overrides=[f"train.total_env_steps={400 * chunks}"])
        with count_compiles() as compiles:
            summary = run.train(cfg, tmp_path / f"run{i}", progress=False)
        assert summary["env_steps"] == 400 * chunks
        seen.append(len(compiles))
    assert seen[2] == seen[1] > 0
