"""bench/report.py on a tiny results folder: one per-study file, one unified file, one broken file."""

from __future__ import annotations

import json

import pytest

from bench import report

H100 = "NVIDIA H100 80GB HBM3"

# Per-study layout of bench.balancer_throughput: 2e6 env steps/s x 4 substeps = 8e6 physics steps/s
# at N = 65536 (target 5e6: met), 2e6 / 4e5 = 5x the C rollout (faster: met).
OLD_BALANCER = {
    "device": H100, "jax": "0.11.2", "substeps": 4,
    "mjx": [{"num_envs": 65536, "steps": 20, "compile_s": 10.0, "best_s": 0.65536, "env_steps_per_s": 2.0e6},
            {"num_envs": 1024, "steps": 20, "compile_s": 9.0, "best_s": 0.1, "env_steps_per_s": 2.0e5}],
    "c_mj_step_1_thread": {"env_steps_per_s": 2.0e4, "actions": 2000},
    "c_rollout": {"env_steps_per_s": 4.0e5, "threads": 16, "batch": 256, "actions": 20},
}

# Unified layout of bench.env_throughput, read defensively: a record with no rate, a failed size, a
# reference not installed, an env entry that is not a dict, a key the report does not know. Panda
# on the H100 reaches 2e9 at N = 4096 (target 1e9: met), 2000x numpy; CartPole's gymnax reference is
# timed at each N.
UNIFIED = {
    "env_throughput": {
        "panda_reach": {"header": {"device": H100, "jax": "0.11.2"}, "substeps": None,
                        "references": {"numpy_host_cpu": {"env_steps_per_s": 1.0e6, "num_envs": 1024},
                                       "numpy_single_env_host_cpu": {"env_steps_per_s": 4.0e3, "num_envs": 1}},
                        "records": [{"num_envs": 4096, "steps": 100, "compile_s": 6.0, "best_s": 2.048e-4,
                                     "env_steps_per_s": 2.0e9},
                                    {"num_envs": 1024, "compile_s": 5.0, "env_steps_per_s": 5.0e8},
                                    {"num_envs": 64, "compile_s": 5.0},
                                    {"num_envs": 1048576, "error": "XlaRuntimeError: RESOURCE_EXHAUSTED\nmore"}]},
        "cartpole": {"header": {"device": H100}, "references": {},
                     "records": [{"num_envs": 16, "compile_s": 1.0, "env_steps_per_s": 3.0e5,
                                  "references": {"gymnax": {"env_steps_per_s": 1.0e5, "ratio": 3.0}}},
                                 {"num_envs": 1, "compile_s": 1.0, "env_steps_per_s": 2.0e4,
                                  "references": {"gymnax": "not installed"}}]},
        "weird": "not a dict",
    },
    "sweep_efficiency": {
        "cartpole_dqn": {"header": {"device": "cpu"},
                         "settings": {"num_envs": 8, "env_steps_per_member": 2048, "updates_per_env_step": 0.5,
                                      "batch_size": 64, "replay": "uniform"},
                         "records": [{"num_members": 1, "compile_s": 7.0, "best_s": 0.1, "s_per_member": 0.1,
                                      "env_steps_per_s": 20480.0, "efficiency": 1.0},
                                     {"num_members": 8, "compile_s": 9.0, "best_s": 0.4, "s_per_member": 0.05,
                                      "env_steps_per_s": 40960.0, "efficiency": 2.0}]},
    },
    "brax_peers": {
        "sac_balancer": {"header": {"device": "cpu"}, "algo": "sac", "env": "balancer", "brax": "0.14.2",
                         "env_steps": 200576, "wall_s": 449.2, "env_steps_per_s": 446.5,
                         "first_eval_at_95": {"env_steps": 93696, "wall_s": 241.1}, "flag_rate": 0.0,
                         "headline_met": False},
        "ppo_balancer": {"header": {"device": "cpu"}, "algo": "ppo", "env": "balancer", "brax": "0.14.2",
                         "env_steps": 2.0e6, "wall_s": 600.0, "env_steps_per_s": 3333.3,
                         "first_eval_at_95": None, "flag_rate": 0.97, "headline_met": True},
    },
    "scaling": {
        "sweep_panda_ddqn_2": {"header": {"device": H100}, "config": "experiments/panda_ddqn.toml", "overrides": [],
                               "num_members": 64, "speedup": 1.9, "max_abs_param_difference": 0.0,
                               "max_abs_metric_difference": 0.0,
                               "records": [{"num_devices": 2, "run_s": 40.0}, {"num_devices": 1, "run_s": 76.0}]},
        "envs_balancer_ddpg_2": {"header": {"device": H100}, "config": "experiments/balancer_ddpg.toml",
                                 "overrides": ["train.num_envs=1024"], "speedup": 1.5, "max_abs_check_difference": 12.5,
                                 "chunks_compared": 4,
                                 "records": [{"num_devices": 1, "env_steps_per_s": 2.0e5,
                                              "time_to_stop_success_s": None},
                                             {"num_devices": 2, "env_steps_per_s": 3.0e5,
                                              "time_to_stop_success_s": 41.0}]},
        "envs_cut_short_2": {"header": {"device": H100}, "records": [{"num_devices": 1}]},
    },
    "future_study": {"anything": 1},
}


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    root = tmp_path_factory.mktemp("bench")
    results = root / "results"
    results.mkdir()
    (results / "balancer_throughput_h100.json").write_text(json.dumps(OLD_BALANCER))
    (results / "nvidia-h100-80gb-hbm3-2026-12-15.json").write_text(json.dumps(UNIFIED))
    (results / "broken.json").write_text("{not json")
    out = root / "REPORT.md"
    assert report.main(["--results", str(results), "--out", str(out)]) == 0
    return root, out.read_text()


def target_row(text: str, start: str) -> str:
    return next(line for line in text.splitlines() if line.startswith(f"| {start}"))


def test_throughput_tables_come_from_both_layouts(generated):
    _, text = generated
    assert "### balancer: `balancer_throughput_h100.json`, NVIDIA H100 80GB HBM3" in text
    # N sorted; physics steps = env steps x 4; ratios against mj_step (1e2) and the rollout (5).
    assert "| 1024 | 200 k | 9.0 | 800 k | 10 | 0.5 |\n| 65536 | 2 M | 10.0 | 8 M | 100 | 5 |" in text
    assert "### panda_reach: `nvidia-h100-80gb-hbm3-2026-12-15.json`, NVIDIA H100 80GB HBM3" in text
    # N = 64 (no rate) dropped; ratios against the batched numpy step and the one-env-at-a-time one.
    assert "| 1024 | 500 M | 5.0 | 500 | 125000 |\n| 4096 | 2 G | 6.0 | 2000 | 500000 |\n\n" in text
    assert ("numpy, host CPU, N = 1024: 1 M env steps/s; numpy one env at a time, host CPU, N = 1: 4 k env steps/s. "
            "N = 1048576 failed: XlaRuntimeError: RESOURCE_EXHAUSTED." in text)


def test_references_timed_at_each_size_get_their_own_columns(generated):
    _, text = generated
    assert "| N | env steps/s | compile s | gymnax env steps/s (same N) | x gymnax |" in text
    assert "| 1 | 20 k | 1.0 | - | - |\n| 16 | 300 k | 1.0 | 100 k | 3 |" in text
    assert "gymnax: not installed." in text


def test_unknown_keys_and_broken_files_are_listed_not_fatal(generated):
    _, text = generated
    assert "| `broken.json` | unknown device | unknown |" in text
    assert "keys not read: future_study" in text


def test_brax_peers_get_one_row_each(generated):
    _, text = generated
    assert ("| sac | balancer | cpu | 0.14.2 | 201 k | 449.2 | 446 | 93.7 k steps, 241.1 s | 0.00 | no |"
            in text)
    assert "| ppo | balancer | cpu | 0.14.2 | 2 M | 600.0 | 3.33 k | never | 0.97 | yes |" in text


def test_scaling_rows_put_one_device_before_all_and_skip_an_unfinished_entry(generated):
    _, text = generated
    sweep_row = target_row(text, "sweep of 64 members")
    assert "| 1 / 2 |" in sweep_row and "76.0 / 40.0 s run" in sweep_row and "1.90x" in sweep_row
    assert "params 0, metrics 0" in sweep_row
    envs_row = target_row(text, "one run, envs sharded")
    assert "200 k / 300 k env steps/s; to the criterion not reached / 41.0 s" in envs_row and "1.50x" in envs_row
    assert "greedy checks 12.5 over 4 chunks" in envs_row and "train.num_envs=1024" in envs_row
    assert "cut_short" not in text


def test_sweep_table_and_settings(generated):
    _, text = generated
    assert "| 8 | 9.0 | 0.4 | 0.05 | 41 k | 2.00 |" in text
    assert "N = 8 envs, 2048 env steps, 0.5 updates per env step, batch 64, uniform replay" in text


def test_targets_are_computed_and_missing_ones_say_not_measured(generated):
    _, text = generated
    assert target_row(text, "Panda env-only >= 1e9").endswith("| 2 G at N = 4096 | "
                                                              "`nvidia-h100-80gb-hbm3-2026-12-15.json` | met |")
    # No Panda file from the CPU; the H100's ratio to the batched numpy step is context, not the verdict.
    assert target_row(text, "Panda env-only >= 50x numpy").endswith(
        "| not measured (the H100 run: JAX on the GPU 2000x numpy on the host CPU) | - | not measured |")
    assert target_row(text, "Balancer MJX >= 5e6").startswith(
        "| Balancer MJX >= 5e6 physics steps/s on the H100 at N = 65536 | 8 M (2 M env steps/s x 4) |")
    assert target_row(text, "Balancer MJX >= 5e6").endswith("| met |")
    assert "| 5x the rollout (400 k env steps/s) | `balancer_throughput_h100.json` | met |" in text
    cartpole = [line for line in text.splitlines() if line.startswith("| CartPole training >= 5x rejax")]
    assert len(cartpole) == 2 and all(line.endswith("| - | not measured |") for line in cartpole)
    assert "## Training: time to result\n\nnot measured: no training records." in text


def test_figures_are_written_as_png(generated):
    root, text = generated
    for name in (report.THROUGHPUT_FIGURE, report.SWEEP_FIGURE):
        assert (root / "figures" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"](figures/{name})" in text
