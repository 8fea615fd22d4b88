"""bench/record.py's schema and bench/report.py: a tiny results folder of hand-built records, one
broken file and one in an older layout; then the committed bench/results/ and bench/REPORT.md."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from bench import record, report

H100 = "NVIDIA H100 80GB HBM3"
BENCH = Path(__file__).resolve().parent.parent / "bench"


def make(study: str, kind: str, data: dict, device: str = H100, **extra) -> dict:
    return record.make_record(study, kind, data, device=device, command=f"python -m bench {study}",
                              commit="0123456789abcdef", **extra)


# bench.balancer_throughput: 2e6 env steps/s x 4 substeps = 8e6 physics steps/s at N = 65536
# (target 5e6: met), 2e6 / 4e5 = 5x the C rollout (faster: met).
BALANCER = make("env_throughput_balancer", "env_throughput", {
    "env": "balancer", "substeps": 4,
    "references": {"mujoco_c_1_thread": {"env_steps_per_s": 2.0e4, "actions": 2000},
                   "mujoco_rollout": {"env_steps_per_s": 4.0e5, "threads": 16, "batch": 256, "actions": 20}},
    "records": [{"num_envs": 65536, "steps": 20, "compile_s": 10.0, "best_s": 0.65536, "env_steps_per_s": 2.0e6},
                {"num_envs": 1024, "steps": 20, "compile_s": 9.0, "best_s": 0.1, "env_steps_per_s": 2.0e5}]},
    versions={"jax": "0.11.2"})

# A record with no rate, a failed size, a reference not installed. Panda on the H100 reaches 2e9 at
# N = 4096 (target 1e9: met), 2000x numpy; CartPole's gymnax reference is timed at each N.
PANDA = make("env_throughput_panda_reach", "env_throughput", {
    "env": "panda_reach", "substeps": None,
    "references": {"numpy_host_cpu": {"env_steps_per_s": 1.0e6, "num_envs": 1024},
                   "numpy_single_env_host_cpu": {"env_steps_per_s": 4.0e3, "num_envs": 1}},
    "records": [{"num_envs": 4096, "steps": 100, "compile_s": 6.0, "best_s": 2.048e-4, "env_steps_per_s": 2.0e9},
                {"num_envs": 1024, "compile_s": 5.0, "env_steps_per_s": 5.0e8},
                {"num_envs": 64, "compile_s": 5.0},
                {"num_envs": 1048576, "error": "XlaRuntimeError: RESOURCE_EXHAUSTED\nmore"}]})
CARTPOLE = make("env_throughput_cartpole", "env_throughput", {
    "env": "cartpole", "substeps": None, "references": {},
    "records": [{"num_envs": 16, "compile_s": 1.0, "env_steps_per_s": 3.0e5,
                 "references": {"gymnax": {"env_steps_per_s": 1.0e5, "ratio": 3.0}}},
                {"num_envs": 1, "compile_s": 1.0, "env_steps_per_s": 2.0e4,
                 "references": {"gymnax": "not installed"}}]})
SWEEP = make("sweep_efficiency_cartpole_dqn", "sweep_efficiency", {
    "config": "experiments/cartpole_dqn.toml", "overrides": [],
    "settings": {"num_envs": 8, "env_steps_per_member": 2048, "updates_per_env_step": 0.5, "batch_size": 64,
                 "replay": "uniform"},
    "records": [{"num_members": 1, "compile_s": 7.0, "best_s": 0.1, "s_per_member": 0.1, "env_steps_per_s": 20480.0,
                 "efficiency": 1.0},
                {"num_members": 8, "compile_s": 9.0, "best_s": 0.4, "s_per_member": 0.05, "env_steps_per_s": 40960.0,
                 "efficiency": 2.0}]}, device="cpu")
SAC = make("brax_peers_sac_balancer", "brax_peers", {
    "algo": "sac", "env": "balancer", "brax": "0.14.2", "env_steps": 200576, "wall_s": 449.2, "env_steps_per_s": 446.5,
    "first_eval_at_95": {"env_steps": 93696, "wall_s": 241.1}, "flag_rate": 0.0, "headline_met": False}, device="cpu")
PPO = make("brax_peers_ppo_balancer", "brax_peers", {
    "algo": "ppo", "env": "balancer", "brax": "0.14.2", "env_steps": 2.0e6, "wall_s": 600.0, "env_steps_per_s": 3333.3,
    "first_eval_at_95": None, "flag_rate": 0.97, "headline_met": True}, device="cpu")
SCALING_SWEEP = make("scaling_sweep_panda_ddqn", "scaling", {
    "what": "sweep", "config": "experiments/panda_ddqn.toml", "overrides": [], "num_members": 64, "speedup": 1.9,
    "max_abs_param_difference": 0.0, "max_abs_metric_difference": 0.0,
    "records": [{"num_devices": 2, "run_s": 40.0}, {"num_devices": 1, "run_s": 76.0}]})
SCALING_ENVS = make("scaling_envs_balancer_ddpg", "scaling", {
    "what": "envs", "config": "experiments/balancer_ddpg.toml", "overrides": ["train.num_envs=1024"], "speedup": 1.5,
    "max_abs_check_difference": 12.5, "chunks_compared": 4,
    "records": [{"num_devices": 1, "env_steps_per_s": 2.0e5, "time_to_stop_success_s": None},
                {"num_devices": 2, "env_steps_per_s": 3.0e5, "time_to_stop_success_s": 41.0}]})
SCALING_CUT = make("scaling_envs_cut_short", "scaling", {
    "what": "envs", "config": "experiments/x.toml", "overrides": [], "records": [{"num_devices": 1}]})
TIME_TO_RESULT = make("time_to_result_balancer_ddpg", "time_to_result", {
    "config": "experiments/balancer_ddpg.toml", "overrides": ["agent.lr=1e-3"],
    "runs": [{"seed": 0, "command_wall_s": 50.0, "in_run_time_to_target_s": 45.0, "env_steps": 131072, "reached": True,
              "eval": {"success_rate": 1.0}},
             {"seed": 1, "command_wall_s": None, "in_run_time_to_target_s": 55.0, "env_steps": 163840, "reached": True,
              "eval": None, "cut": "stopped before the held-out eval"},
             {"seed": 2, "command_wall_s": 90.0, "in_run_time_to_target_s": None, "env_steps": 983040,
              "reached": False, "eval": {"success_rate": 0.25}}]}, note="A note for the reader.")
# The floor of panda_reach: the H100's best measured 2e9 is 50 % of a 4e9 memory floor, 20 % of XLA's traffic.
FLOOR = make("floor", "floor", {"envs": {"panda_reach": {
    "flops_per_env_step": 1200.0, "transcendentals_per_env_step": 40.0, "xla_bytes_accessed_per_env_step": 300.0,
    "state_bytes_per_env": 375.0,
    "h100_ceiling_env_steps_per_s": {"memory_floor": 4.0e9, "xla_traffic": 1.0e10, "arithmetic": 3.35e10}}}},
    device="cpu")
# Acrobot against rejax, cold and warm: rejax 2x ours cold, 0.5x warm; seed 1 of rejax cold not reached.
RACE = make("race_acrobot", "race", {
    "env": "acrobot", "target_return": -100.0, "criterion": "mean greedy return >= -100 over >= 100 episodes",
    "config": "experiments/acrobot_dqn_race.toml", "overrides": ["train.stop_return=-100.0"], "seeds": [0, 1],
    "caches": ["cold", "warm"], "notes": [],
    "table": [{"impl": "jaxrl-robots acrobot_dqn_race", "cache": "cold", "runs": 2, "reached": 2, "median_time_s": 10.0,
               "median_compile_wall_s": 6.0, "median_steps_to_target": 16384.0, "time_ratio_vs_ours": 1.0},
              {"impl": "jaxrl-robots acrobot_dqn_race", "cache": "warm", "runs": 2, "reached": 2, "median_time_s": 4.0,
               "median_compile_wall_s": 1.0, "median_steps_to_target": 16384.0, "time_ratio_vs_ours": 1.0},
              {"impl": "rejax 0.1.3 DQN", "cache": "cold", "runs": 2, "reached": 1, "median_time_s": 20.0,
               "median_compile_wall_s": 15.0, "median_steps_to_target": 15000, "time_ratio_vs_ours": 2.0},
              {"impl": "rejax 0.1.3 DQN", "cache": "warm", "runs": 2, "reached": 2, "median_time_s": 2.0,
               "median_compile_wall_s": 0.5, "median_steps_to_target": 15000, "time_ratio_vs_ours": 0.5}],
    "runs": [{"impl": "jaxrl-robots acrobot_dqn_race", "seed": 0, "cache": "cold", "time_s": 9.0,
              "steps_to_target": 14336.0, "held_out": {"mean_return": -94.2}},
             {"impl": "jaxrl-robots acrobot_dqn_race", "seed": 1, "cache": "cold", "time_s": 11.0,
              "steps_to_target": 18432.0, "held_out": {"mean_return": -90.5}},
             {"impl": "rejax 0.1.3 DQN", "seed": 0, "cache": "cold", "time_s": 20.0, "steps_to_target": 15000},
             {"impl": "rejax 0.1.3 DQN", "seed": 1, "cache": "cold", "time_s": None, "steps_to_target": None}]},
    device="cpu")
BREAKDOWN = make("compile_breakdown_cartpole_dqn", "compile_breakdown", {
    "config": "experiments/cartpole_dqn.toml", "overrides": [], "cache": "cold",
    "programs": [{"program": "init", "trace_s": 0.25, "lower_s": 0.05, "compile_s": 0.5, "first_call_s": 0.01,
                  "hlo_ops": 300, "cache_hit": False},
                 {"program": "run_iterations", "trace_s": 1.0, "lower_s": 0.5, "compile_s": 4.0, "first_call_s": 0.3,
                  "hlo_ops": 5000, "cache_hit": False}]}, device="cpu")
# Cold and warm compilation cache per seed (bench.time_to_result --caches cold,warm): a median per cache.
TIME_TO_RESULT_CACHES = make("time_to_result_balancer_d4pg", "time_to_result", {
    "config": "experiments/balancer_d4pg.toml", "overrides": [],
    "runs": [{"seed": 0, "cache": "cold", "command_wall_s": 60.0, "in_run_time_to_target_s": 55.0, "env_steps": 131072,
              "reached": True, "eval": {"success_rate": 0.97}},
             {"seed": 0, "cache": "warm", "command_wall_s": 30.0, "in_run_time_to_target_s": 25.0, "env_steps": 131072,
              "reached": True, "eval": {"success_rate": 0.97}}]})
# Every size failed: a table with no rows and the error, and no curve in the figure.
FAILED = make("env_throughput_explorer", "env_throughput", {
    "env": "explorer", "substeps": 5, "references": {}, "records": [{"num_envs": 4096, "error": "OOM"}]})
RECORDS = [BALANCER, PANDA, CARTPOLE, SWEEP, SAC, PPO, SCALING_SWEEP, SCALING_ENVS, SCALING_CUT, TIME_TO_RESULT, FLOOR,
           FAILED, RACE, BREAKDOWN, TIME_TO_RESULT_CACHES]


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    root = tmp_path_factory.mktemp("bench")
    results = root / "results"
    for rec in RECORDS:
        record.write_record(rec, results)
    (results / "broken.json").write_text("{not json")
    (results / "balancer_throughput_h100.json").write_text(json.dumps({"device": H100, "mjx": []}))
    out = root / "REPORT.md"
    assert report.main(["--results", str(results), "--out", str(out)]) == 0
    return root, out.read_text()


def target_row(text: str, start: str) -> str:
    return next(line for line in text.splitlines() if line.startswith(f"| {start}"))


def test_device_class_of_the_device_kinds():
    assert [record.device_class(d) for d in ("cpu", H100, "NVIDIA H200", "NVIDIA A100-SXM4-40GB")] == [
        "cpu", "h100", "h200", "nvidia-a100-sxm4-40gb"]


def test_a_record_names_its_file_and_a_newer_one_replaces_it(tmp_path):
    first = record.write_record(SWEEP, tmp_path)
    assert first.name == "sweep_efficiency_cartpole_dqn_cpu.json"
    newer = {**SWEEP, "data": {**SWEEP["data"], "records": SWEEP["data"]["records"][:1]}}
    assert record.write_record(newer, tmp_path) == first
    assert [p.name for p in tmp_path.iterdir()] == [first.name]
    assert json.loads(first.read_text()) == newer
    ((name, loaded, errors),) = record.load(tmp_path)
    assert (name, loaded, errors) == (first.name, newer, [])


def test_validate_names_each_problem():
    assert record.validate(SWEEP, "sweep_efficiency_cartpole_dqn_cpu.json") == []
    assert record.validate([]) == ["not a JSON object"]
    missing = {k: v for k, v in SWEEP.items() if k != "commit"}
    assert record.validate(missing) == ["commit: missing"]
    assert record.validate({**SWEEP, "date": "x"}) == ["date: not a field of the schema"]
    assert record.validate({**SWEEP, "schema": 0}) == ["schema: 0, this code reads 1"]
    assert record.validate({**SWEEP, "device_class": "h100"}) == [
        "device_class: 'h100', but device 'cpu' is 'cpu'"]
    assert record.validate({**SWEEP, "kind": "guess"})[0].startswith("kind: 'guess', expected one of time_to_result")
    assert record.validate({**SWEEP, "data": {"config": "c", "settings": {}}}) == ["data.records: missing"]
    assert record.validate({**SWEEP, "data": {**SWEEP["data"], "records": [1]}}) == [
        "data.records: expected a list of objects"]
    assert record.validate({**SAC, "data": {**SAC["data"], "flag_rate": "high"}}) == [
        "data.flag_rate: str, expected int or float"]
    assert record.validate({**SWEEP, "commit": 7}) == ["commit: int, expected str"]
    assert record.validate(SWEEP, "cpu-2026-12-14.json") == [
        "file name cpu-2026-12-14.json, expected sweep_efficiency_cartpole_dqn_cpu.json"]
    with pytest.raises(ValueError, match="data.runs: missing"):
        record.make_record("time_to_result_x", "time_to_result", {"config": "c", "overrides": []}, device="cpu",
                           command="c")


def test_commit_comes_from_the_environment_where_there_is_no_git(monkeypatch):
    monkeypatch.setenv("BENCH_COMMIT", "feedc0de")
    assert record.code_commit() == "feedc0de"
    assert record.make_record("floor", "floor", {"envs": {}}, device="cpu", command="c")["commit"] == "feedc0de"


def test_throughput_tables_and_their_references(generated):
    _, text = generated
    assert "### balancer, NVIDIA H100 80GB HBM3" in text
    # N sorted; physics steps = env steps x 4; ratios against mj_step (1e2) and the rollout (5).
    assert "| 1024 | 200 k | 9.0 | 800 k | 10 | 0.5 |\n| 65536 | 2 M | 10.0 | 8 M | 100 | 5 |" in text
    assert ("From `env_throughput_balancer_h100.json`: NVIDIA H100 80GB HBM3, commit `0123456789ab`, "
            "`python -m bench env_throughput_balancer`." in text)
    assert "### panda_reach, NVIDIA H100 80GB HBM3" in text
    # N = 64 (no rate) dropped; ratios against the batched numpy step and the one-env-at-a-time one.
    assert "| 1024 | 500 M | 5.0 | 500 | 125000 |\n| 4096 | 2 G | 6.0 | 2000 | 500000 |\n\n" in text
    assert ("numpy, host CPU, N = 1024: 1 M env steps/s; numpy one env at a time, host CPU, N = 1: 4 k env steps/s. "
            "N = 1048576 failed: XlaRuntimeError: RESOURCE_EXHAUSTED." in text)


def test_references_timed_at_each_size_get_their_own_columns(generated):
    _, text = generated
    assert "| N | env steps/s | compile s | gymnax env steps/s (same N) | x gymnax |" in text
    assert "| 1 | 20 k | 1.0 | - | - |\n| 16 | 300 k | 1.0 | 100 k | 3 |" in text
    assert "gymnax: not installed." in text


def test_files_that_do_not_validate_are_listed_not_fatal(generated):
    _, text = generated
    assert "| `broken.json` | - | not read: unreadable: " in text
    row = target_row(text, "`balancer_throughput_h100.json`")
    assert "not read: schema: missing" in row and "data: missing" in row
    assert "| `time_to_result_balancer_ddpg_h100.json` | time_to_result_balancer_ddpg | time_to_result |" in text


def test_time_to_result_rows_and_median(generated):
    _, text = generated
    assert "| 0 | 50.0 | 45.0 | 131 k | yes | 1.00 |  |" in text
    assert "| 1 | - | 55.0 | 164 k | yes | - | yes |" in text
    assert "| 2 | 90.0 | - | 983 k | no | 0.25 |  |" in text
    assert "| median | 70.0 | 50.0 | 164 k | 2 / 3 |  |  |" in text
    assert "Config `experiments/balancer_ddpg.toml`, overrides `agent.lr=1e-3`." in text
    assert "A note for the reader." in text


def test_race_rows_per_implementation_and_cache(generated):
    _, text = generated
    assert "### acrobot to a greedy return of -100, cpu" in text
    assert target_row(text, "jaxrl-robots acrobot_dqn_race | cold").startswith(
        "| jaxrl-robots acrobot_dqn_race | cold | 9.0 (14.3 k) | 11.0 (18.4 k) | 10.0 | 6.0 | 16.4 k | 2 / 2 | "
        "-94.2 / -90.5 | 1.00 |")
    assert target_row(text, "rejax 0.1.3 DQN | cold").startswith(
        "| rejax 0.1.3 DQN | cold | 20.0 (15 k) | not reached | 20.0 | 15.0 | 15 k | 1 / 2 | - | 2.00 |")
    assert "| rejax 0.1.3 DQN | warm | not measured | not measured | 2.0 |" in text


def test_time_to_result_runs_of_each_cache_get_their_median(generated):
    _, text = generated
    assert "| seed | compilation cache | command wall s |" in text
    assert "| 0 | warm | 30.0 | 25.0 | 131 k | yes | 0.97 |  |" in text
    assert "| median | cold | 60.0 | 55.0 | 131 k | 1 / 1 |  |  |" in text
    assert "| median | warm | 30.0 | 25.0 | 131 k | 1 / 1 |  |  |" in text


def test_compile_breakdown_rows_and_total(generated):
    _, text = generated
    assert "### experiments/cartpole_dqn.toml, cpu, cold cache" in text
    assert "| run_iterations | 1.00 | 0.50 | 4.00 | 0.30 | 5 k | no |" in text
    assert "| all | 1.25 | 0.55 | 4.50 | 0.31 |  |  |" in text


def test_brax_peers_get_one_row_each(generated):
    _, text = generated
    assert ("| sac | balancer | cpu | 0.14.2 | 201 k | 449.2 | 446 | 93.7 k steps, 241.1 s | 0.00 | no |"
            in text)
    assert "| ppo | balancer | cpu | 0.14.2 | 2 M | 600.0 | 3.33 k | never | 0.97 | yes |" in text


def test_scaling_rows_put_one_device_before_all_and_say_when_unfinished(generated):
    _, text = generated
    sweep_row = target_row(text, "sweep of 64 members")
    assert "| 1 / 2 |" in sweep_row and "76.0 / 40.0 s run" in sweep_row and "1.90x" in sweep_row
    assert "params 0, metrics 0" in sweep_row
    envs_row = target_row(text, "one run, envs sharded")
    assert "200 k / 300 k env steps/s; to the criterion not reached / 41.0 s" in envs_row and "1.50x" in envs_row
    assert "greedy checks 12.5 over 4 chunks" in envs_row and "train.num_envs=1024" in envs_row
    cut_row = target_row(text, "envs | experiments/x.toml")
    assert "unfinished: not two records" in cut_row and "`scaling_envs_cut_short_h100.json`" in cut_row


def test_sweep_table_and_settings(generated):
    _, text = generated
    assert "| 8 | 9.0 | 0.4 | 0.05 | 41 k | 2.00 |" in text
    assert "N = 8 envs, 2048 env steps, 0.5 updates per env step, batch 64, uniform replay" in text


def test_targets_are_computed_and_missing_ones_say_not_measured(generated):
    _, text = generated
    assert target_row(text, "Panda env-only >= 1e9").endswith("| 2 G at N = 4096 | "
                                                              "`env_throughput_panda_reach_h100.json` | met |")
    # No Panda record from the CPU; the H100's ratio to the batched numpy step is context, not the verdict.
    assert target_row(text, "Panda env-only >= 50x numpy").endswith(
        "| not measured (the H100 run: JAX on the GPU 2000x numpy on the host CPU) | - | not measured |")
    assert target_row(text, "Balancer MJX >= 5e6").startswith(
        "| Balancer MJX >= 5e6 physics steps/s on the H100 at N = 65536 | 8 M (2 M env steps/s x 4) |")
    assert target_row(text, "Balancer MJX >= 5e6").endswith("| met |")
    assert "| 5x the rollout (400 k env steps/s) | `env_throughput_balancer_h100.json` | met |" in text
    cartpole = [line for line in text.splitlines() if line.startswith("| CartPole training >= 5x rejax")]
    assert len(cartpole) == 2 and all(line.endswith("| - | not measured |") for line in cartpole)
    assert "## CartPole against peers\n\nCartPole-v1 time" in text
    assert "not measured: no `cartpole_vs_peers` records." in text



def test_floor_row_sets_the_best_h100_rate_against_its_ceilings(generated):
    _, text = generated
    assert target_row(text, "panda_reach | 1.2e+03 | 40 | 300 | 375 |").endswith(
        "| 4 G / 10 G / 33.5 G | 2 G (`env_throughput_panda_reach_h100.json`) | 50 % / 20 % | `floor_cpu.json` |")
    assert "N = 4096 failed: OOM." in text


def test_figures_are_written_as_png(generated):
    root, text = generated
    for name in (report.THROUGHPUT_FIGURE, report.SWEEP_FIGURE):
        assert (root / "figures" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"](figures/{name})" in text


def test_every_committed_result_validates():
    loaded = record.load(BENCH / "results")
    assert loaded, "bench/results/ is empty"
    assert {name: errors for name, _, errors in loaded if errors} == {}
    studies = [(rec["study"], rec["device_class"]) for _, rec, _ in loaded]
    assert len(studies) == len(set(studies))


def test_the_committed_report_renders_every_result_and_is_up_to_date(tmp_path):
    text = report.render(record.load(BENCH / "results"), tmp_path / "figures")
    for path in sorted((BENCH / "results").glob("*.json")):
        index_row = target_row(text, f"`{path.name}`")
        assert "not read" not in index_row
        assert text.count(f"`{path.name}`") >= 2, f"{path.name} is in the index but no table names it"
    assert (BENCH / "REPORT.md").read_text(encoding="utf-8") == text, "regenerate it: python -m bench report"


OCCASION = re.compile(r"session [0-9]|session-[0-9]|_session[0-9]", re.IGNORECASE)
OCCASION_IN_NAME = re.compile(r"\d{4}-\d{2}-\d{2}|-before\b|-after\b|-warmup\b|session", re.IGNORECASE)


def test_nothing_in_bench_names_an_occasion():
    files = [p for p in BENCH.rglob("*") if p.is_file() and "__pycache__" not in p.parts
             and not any(part.startswith(".venv") for part in p.parts)
             and p.suffix != ".png"]
    assert [p.name for p in files if OCCASION_IN_NAME.search(p.name)] == []
    assert [p.name for p in files if OCCASION.search(p.read_text(encoding="utf-8", errors="replace"))] == []


def test_rate_rounds_before_it_picks_the_prefix():
    assert [report.rate(x) for x in (999_996_277.0, 999.6, 999_499.0, 14_100.0, 88.7e6, 5.0, None)] == [
        "1 G", "1 k", "999 k", "14.1 k", "88.7 M", "5", "-"]
