"""Every experiment config in `experiments/` loads, validates, builds its env and agent, and names
itself in its own command line."""

from __future__ import annotations

from pathlib import Path

import pytest

from jaxrl_robots import config, run

EXPERIMENTS = sorted((Path(__file__).resolve().parent.parent / "experiments").glob("*.toml"))


def test_the_issue_experiments_exist():
    names = {p.stem for p in EXPERIMENTS}
    assert {"panda_ddqn_paper", "panda_dqn_paper", "panda_reach", "panda_ddqn_strict", "acrobot_dqn", "balancer_ddpg",
            "balancer_d4pg", "balancer_td3", "balancer_dqn", "balancer_per_dqn", "balancer_c51"} <= names


@pytest.mark.parametrize("path", EXPERIMENTS, ids=[p.stem for p in EXPERIMENTS])
def test_experiment_config_builds(path):
    cfg = config.load(path)
    run.build(cfg)  # env name and params, agent against the env's action space
    # The header comment's command names this file (copied configs keep their source's name).
    commands = [line for line in path.read_text().splitlines() if line.startswith("#") and "jaxrl-robots " in line]
    assert commands and all(f"experiments/{path.name}" in line for line in commands), commands


def test_derived_experiments_differ_from_their_source_only_where_their_header_says():
    import dataclasses

    h16, h32 = config.load("experiments/explorer_dqn_h16.toml"), config.load("experiments/explorer_dqn_h32.toml")
    assert h32.env_params == {**h16.env_params, "history": 32}
    assert dataclasses.replace(h32, env=h16.env) == h16
    bays = config.load("experiments/explorer_dqn_bays.toml")
    assert bays.env_params == {**h16.env_params, "pocket_prob": 0.25, "pocket_bay_share": 1.0}
    assert dataclasses.replace(bays, env=h16.env, train=h16.train) == h16
    assert bays.train == dataclasses.replace(h16.train, keep_best=False)
    assert run.build(bays)[0].env.env.config.pocket_bay_share == 1.0  # inside AutoReset

    base = config.load("experiments/spherical_ddpg.toml")
    corners = config.load("experiments/spherical_ddpg_corners.toml")
    assert corners.env_params == {**base.env_params, "polygon_share": 0.25}
    assert corners.train == dataclasses.replace(base.train, total_env_steps=1_179_648, keep_best=True)
    assert dataclasses.replace(corners, env=base.env, train=base.train) == base
    assert run.build(corners)[0].env.env.config.polygon_share == 0.25  # inside AutoReset
    fast = config.load("experiments/spherical_ddpg_fast.toml")
    assert fast.env_params == {**corners.env_params, "speed_weight": 25.0, "speed_scale": 0.7}
    assert fast.train == dataclasses.replace(corners.train, total_env_steps=1_310_720, eval_envs=256, stop_success=1.0)
    assert fast.check_env_params == {**fast.env_params, "curve_seed": 1}  # a validation bank for the check
    trainer = run.build(fast)[0]
    assert trainer.check_env.env.config == dataclasses.replace(trainer.env.env.config, curve_seed=1)
    assert dataclasses.replace(fast, env=corners.env, train=corners.train) == corners
