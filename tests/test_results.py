"""Every committed result (`experiments/results/<name>/`) reproduces its `eval.json` without
retraining: `jaxrl-robots eval` on the committed policy and config gives the same numbers."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from jaxrl_robots import run

RESULTS = Path(__file__).resolve().parent.parent / "experiments" / "results"
COMMITTED = sorted(p.parent.name for p in RESULTS.glob("*/eval.json"))

# `run.evaluate` compiles a fresh program per call; results of the same env, network shapes and
# eval shape lower to the same XLA program, which this module's persistent compilation cache
# compiles once and loads for the others (each result is still evaluated in full).
pytestmark = pytest.mark.usefixtures("jax_cache_dir")


def test_there_are_committed_results():
    assert {"panda_ddqn_paper", "panda_reach", "panda_ddqn_strict", "cartpole_dqn", "cartpole_per", "cartpole_c51",
            "acrobot_dqn", "balancer_ddpg", "balancer_d4pg", "balancer_dqn"} <= set(COMMITTED)


@pytest.mark.parametrize("name", COMMITTED)
def test_committed_policy_reproduces_its_eval(name):
    expected = json.loads((RESULTS / name / "eval.json").read_text())
    got = run.evaluate(RESULTS / name)
    assert got["episodes"] == expected["episodes"] and got["seed"] == expected["seed"]
    # Same policy, same seed, same program: equal up to float32 summation order on another CPU.
    # MJX's solver sums in an order the CPU's vector width decides, and over hundreds of steps a
    # last-bit difference can move an episode's end by a step: 1 % on the totals, 2 episodes.
    mjx = expected["env"].startswith(("balancer", "spherical"))
    tolerance = {"rel": 1e-2, "abs": 2e-2} if mjx else {"abs": 1e-3}
    keys = [k for k in expected if k in ("success_rate", "mean_return", "mean_length") or k.startswith("final_")]
    for key in keys:
        assert got[key] == pytest.approx(expected[key], **tolerance), key
