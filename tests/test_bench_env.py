"""`python -m bench env` (bench/env_throughput.py): the random-action rollout of Discrete and Box envs,
the fields of a record, the merge of runs into one results file, a failing size, the entry point.

Only classic envs at N = 2 or 3 and 3 steps (an MJX compile takes 10-20 s); no time is asserted.
"""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import pytest

from bench import __main__ as bench_main
from bench import env_throughput
from bench.timing import device_slug, make_env_rollout, make_random_actions, run_header, update_results
from envs_mjx.core import Box, Discrete

RECORD_FIELDS = ("device", "jax", "mujoco", "mujoco_mjx", "float", "matmul_precision", "date", "env", "num_envs",
                 "steps", "substeps", "compile_s", "best_s", "env_steps_per_s", "references")


def run(tmp_path, envs: str, sizes: str = "2", name: str = "results.json") -> dict:
    return env_throughput.main(["--envs", envs, "--sizes", sizes, "--steps", "3", "--out", str(tmp_path / name)])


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
    header = run_header()
    for name, entry in entries.items():
        assert entry["env"] == name and entry["substeps"] is None
        (record,) = entry["records"]
        assert all(f in record for f in RECORD_FIELDS), [f for f in RECORD_FIELDS if f not in record]
        assert {k: record[k] for k in header} == header
        assert (record["env"], record["num_envs"], record["steps"]) == (name, 2, 3)
        assert record["compile_s"] > 0 and record["best_s"] > 0
        assert record["env_steps_per_s"] == pytest.approx(2 * 3 / record["best_s"])
        gymnax = record["references"]["gymnax"]  # a peer of both
        assert gymnax == "not installed" or gymnax["ratio"] == pytest.approx(
            record["env_steps_per_s"] / gymnax["env_steps_per_s"])
    on_disk = json.loads((tmp_path / "results.json").read_text())["env_throughput"]
    assert on_disk == json.loads(json.dumps(entries))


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


def test_two_runs_into_one_file_keep_both_envs(tmp_path):
    bench_main.main(["env", "--envs", "cartpole", "--sizes", "2", "--steps", "3", "--out", str(tmp_path / "r.json")])
    bench_main.main(["env", "--envs", "pendulum", "--sizes", "2", "--steps", "3", "--out", str(tmp_path / "r.json")])
    data = json.loads((tmp_path / "r.json").read_text())
    assert sorted(data["env_throughput"]) == ["cartpole", "pendulum"]
    assert [r["num_envs"] for r in data["env_throughput"]["cartpole"]["records"]] == [2]


def test_a_record_replaces_the_one_of_the_same_size_and_others_stay(tmp_path):
    path = tmp_path / "r.json"
    path.write_text(json.dumps({"sweep_efficiency": {"x": 1}}))
    update_results(path, "env_throughput", "a", {"env": "a", "records": [{"num_envs": 4, "v": "old"},
                                                                         {"num_envs": 16, "v": "old"}]})
    update_results(path, "env_throughput", "b", {"env": "b", "records": [{"num_envs": 1, "v": "b"}]})
    update_results(path, "env_throughput", "a", {"env": "a", "note": "new", "records": [{"num_envs": 4, "v": "new"},
                                                                                        {"num_envs": 1, "v": "new"}]})
    data = json.loads(path.read_text())
    assert data["sweep_efficiency"] == {"x": 1}
    assert data["env_throughput"]["b"]["records"] == [{"num_envs": 1, "v": "b"}]
    a = data["env_throughput"]["a"]
    assert a["note"] == "new"
    assert [(r["num_envs"], r["v"]) for r in a["records"]] == [(1, "new"), (4, "new"), (16, "old")]


def test_a_failing_size_is_recorded_and_the_run_goes_on(tmp_path, monkeypatch):
    real_time_env = env_throughput.time_env

    def time_env(env, num_envs, steps):
        if num_envs == 3:
            raise MemoryError("RESOURCE_EXHAUSTED: out of memory (pretend)")
        return real_time_env(env, num_envs, steps)

    monkeypatch.setattr(env_throughput, "time_env", time_env)
    (failed, done) = run(tmp_path, "pendulum", sizes="3,2")["pendulum"]["records"]
    assert failed["num_envs"] == 3 and failed["error"].startswith("MemoryError: RESOURCE_EXHAUSTED")
    assert "env_steps_per_s" not in failed
    assert done["num_envs"] == 2 and done["env_steps_per_s"] > 0
    on_disk = json.loads((tmp_path / "results.json").read_text())["env_throughput"]["pendulum"]["records"]
    assert [r["num_envs"] for r in on_disk] == [2, 3]


def test_default_sizes_are_powers_of_4_to_1024_on_cpu_and_65536_elsewhere():
    assert env_throughput.default_sizes("cpu") == (1, 4, 16, 64, 256, 1024)
    assert env_throughput.default_sizes("gpu") == (1, 4, 16, 64, 256, 1024, 4096, 16384, 65536)


def test_results_file_is_named_for_the_device_and_day(tmp_path):
    assert device_slug("NVIDIA H100 80GB HBM3") == "nvidia-h100-80gb-hbm3"
    assert device_slug("cpu") == "cpu"
    path = env_throughput.results_path(str(tmp_path))
    assert path.parent == tmp_path and path.name.startswith(device_slug(jax.devices()[0].device_kind) + "-")
    assert env_throughput.results_path(str(tmp_path / "x.json")) == tmp_path / "x.json"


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
