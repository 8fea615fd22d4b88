"""`python -m bench env` (bench/env_throughput.py): the random-action rollout of Discrete and Box envs,
the fields of a record, one record per env and device class, a failing size, the entry point.

Only classic envs at N = 2 or 3 and 3 steps (an MJX compile takes 10-20 s); no time is asserted.
"""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import pytest

from bench import __main__ as bench_main
from bench import env_throughput, record
from bench.timing import make_env_rollout, make_random_actions, versions
from envs_mjx.core import Box, Discrete

SIZE_FIELDS = ("num_envs", "steps", "compile_s", "best_s", "env_steps_per_s", "references")
CLASS = record.device_class(jax.devices()[0].device_kind)


def run(tmp_path, envs: str, sizes: str = "2") -> dict:
    return env_throughput.main(["--envs", envs, "--sizes", sizes, "--steps", "3", "--out", str(tmp_path)])


def on_disk(tmp_path, env: str) -> dict:
    path = tmp_path / f"env_throughput_{env}_{CLASS}.json"
    data = json.loads(path.read_text())
    assert record.validate(data, path.name) == []
    return data


def test_random_actions_are_indices_for_discrete_and_in_bounds_for_box():
    key = jax.random.key(0)
    index = make_random_actions(Discrete(3))(key, 1000)
    assert index.shape == (1000,) and jnp.issubdtype(index.dtype, jnp.integer)
    assert set(index.tolist()) == {0, 1, 2}
    box = make_random_actions(Box(low=(-2.0, 0.0), high=(2.0, 0.5)))(key, 1000)
    assert box.shape == (1000, 2) and box.dtype == jnp.float32
    assert float(box[:, 0].min()) >= -2.0 and float(box[:, 0].max()) <= 2.0
    assert float(box[:, 1].min()) >= 0.0 and float(box[:, 1].max()) <= 0.5
    assert float(box[:, 0].min()) < -1.0 and float(box[:, 1].max()) > 0.25  # spread over the box, not a corner


def test_records_of_a_discrete_and_a_box_env_have_every_field_and_positive_rates(tmp_path):
    entries = run(tmp_path, "cartpole,pendulum")  # Discrete(2), Box((-2,), (2,))
    for name, entry in entries.items():
        assert entry["env"] == name and entry["substeps"] is None
        (size,) = entry["records"]
        assert all(f in size for f in SIZE_FIELDS), [f for f in SIZE_FIELDS if f not in size]
        assert (size["num_envs"], size["steps"]) == (2, 3)
        assert size["compile_s"] > 0 and size["best_s"] > 0
        assert size["env_steps_per_s"] == pytest.approx(2 * 3 / size["best_s"])
        gymnax = size["references"]["gymnax"]  # a peer of both
        assert gymnax == "not installed" or gymnax["ratio"] == pytest.approx(
            size["env_steps_per_s"] / gymnax["env_steps_per_s"])
        saved = on_disk(tmp_path, name)
        assert saved["data"] == json.loads(json.dumps(entry))
        assert (saved["study"], saved["kind"]) == (f"env_throughput_{name}", "env_throughput")
        assert saved["device"] == jax.devices()[0].device_kind and saved["versions"] == versions()
        assert saved["command"].startswith("python -m bench.env_throughput --envs cartpole,pendulum")
        assert saved["commit"]


def test_ratios_are_ours_over_the_reference_and_absent_where_ours_failed():
    refs = env_throughput.with_ratios({"c": {"env_steps_per_s": 4.0}, "gymnax": "not installed"}, 10.0)
    assert refs == {"c": {"env_steps_per_s": 4.0, "ratio": 2.5}, "gymnax": "not installed"}
    assert env_throughput.with_ratios({"c": {"env_steps_per_s": 4.0}}, None) == {"c": {"env_steps_per_s": 4.0}}


def test_gymnax_cartpole_in_the_same_scan_ends_as_many_episodes_as_ours():
    gymnax = pytest.importorskip("gymnax")
    from envs_mjx import make
    from envs_mjx.core import AutoReset

    # Random CartPole-v1 episodes last about 22 steps: 4 envs x 400 steps end about 70 episodes.
    env, params = gymnax.make("CartPole-v1")
    theirs = int(env_throughput.make_gymnax_rollout(env, params, Discrete(2), 4, 400)(jax.random.key(0)))
    ours = int(make_env_rollout(AutoReset(make("cartpole")), 4, 400)(jax.random.key(0)))
    assert 50 < theirs < 100 and 50 < ours < 100


def test_two_runs_write_one_file_per_env_and_a_newer_run_replaces_its_env(tmp_path):
    bench_main.main(["env", "--envs", "cartpole", "--sizes", "2,3", "--steps", "3", "--out", str(tmp_path)])
    bench_main.main(["env", "--envs", "pendulum", "--sizes", "2", "--steps", "3", "--out", str(tmp_path)])
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"env_throughput_cartpole_{CLASS}.json",
                                                          f"env_throughput_pendulum_{CLASS}.json"]
    assert [r["num_envs"] for r in on_disk(tmp_path, "cartpole")["data"]["records"]] == [2, 3]
    bench_main.main(["env", "--envs", "cartpole", "--sizes", "4", "--steps", "3", "--out", str(tmp_path)])
    assert [r["num_envs"] for r in on_disk(tmp_path, "cartpole")["data"]["records"]] == [4]
    assert [r["num_envs"] for r in on_disk(tmp_path, "pendulum")["data"]["records"]] == [2]


def test_a_failing_size_is_recorded_and_the_run_goes_on(tmp_path, monkeypatch):
    real_time_env = env_throughput.time_env

    def time_env(env, num_envs, steps):
        if num_envs == 3:
            raise MemoryError("RESOURCE_EXHAUSTED: out of memory (pretend)")
        return real_time_env(env, num_envs, steps)

    monkeypatch.setattr(env_throughput, "time_env", time_env)
    (done, failed) = run(tmp_path, "pendulum", sizes="3,2")["pendulum"]["records"]  # sorted by N
    assert failed["num_envs"] == 3 and failed["error"].startswith("MemoryError: RESOURCE_EXHAUSTED")
    assert "env_steps_per_s" not in failed
    assert done["num_envs"] == 2 and done["env_steps_per_s"] > 0
    assert [r["num_envs"] for r in on_disk(tmp_path, "pendulum")["data"]["records"]] == [2, 3]


def test_default_sizes_are_powers_of_4_to_1024_on_cpu_and_65536_elsewhere():
    assert env_throughput.default_sizes("cpu") == (1, 4, 16, 64, 256, 1024)
    assert env_throughput.default_sizes("gpu") == (1, 4, 16, 64, 256, 1024, 4096, 16384, 65536)


def test_env_names_resolve_the_panda_alias_and_refuse_unknown_ones():
    assert env_throughput.env_names("panda,cartpole") == ("panda_reach", "cartpole")
    with pytest.raises(Exception, match="unknown env nope"):
        env_throughput.env_names("cartpole,nope")


def test_a_command_whose_module_is_missing_exits_with_a_message(monkeypatch, capsys):
    monkeypatch.setitem(bench_main.COMMANDS, "report", ("bench.no_such_module", "missing"))
    with pytest.raises(SystemExit) as exit_info:
        bench_main.main(["report", "--anything"])
    assert exit_info.value.code == 2
    assert "bench.no_such_module is not there yet" in capsys.readouterr().err
