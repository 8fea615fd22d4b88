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
