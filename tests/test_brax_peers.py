"""bench/brax_peers.py without training: the action mapping against `to_brax`, the budget fitting
against brax's epoch arithmetic, and the entry a stubbed trainer leaves in the results file."""

from __future__ import annotations

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs_mjx
from bench import brax_peers, record
from envs_mjx.brax_compat import to_brax
from envs_mjx.core import AutoReset
from jaxrl_robots.evaluate import make_evaluate


def test_our_action_steps_our_env_as_to_brax_steps_it():
    """Pendulum (torque in [-2, 2]) from one start state, one step under brax actions a: our env
    under our_action(a) lands where to_brax's env lands under a."""
    env = envs_mjx.make("pendulum")
    benv = to_brax(env)
    key = jax.random.key(0)
    for a in (-1.0, -0.5, 0.0, 0.25, 1.0):
        brax_action = jnp.full((1,), a)
        ours = env.step(env.reset(key), brax_peers.our_action(env.spec.action, brax_action))
        theirs = benv.step(benv.reset(key), brax_action)
        np.testing.assert_array_equal(ours.obs, theirs.obs)
        np.testing.assert_array_equal(ours.reward, theirs.reward)


def test_our_action_maps_brax_bounds_onto_the_balancers():
    space = envs_mjx.make("balancer").spec.action  # wheel acceleration in [-4, 4] m/s^2
    np.testing.assert_array_equal(brax_peers.our_action(space, jnp.array([[-1.0], [0.0], [1.0]])),
                                  [[-4.0], [0.0], [4.0]])


@pytest.mark.parametrize("budget, num_envs, batch_size, num_evals, env_steps", [
    (20_000, 128, 64, 3, 20_480),              # 2 training steps of 10 240
    (2_000_000, 2048, 1024, 14, 2_129_920),    # the published shape: 13 training steps of 163 840
    (5_000_000, 2048, 1024, 17, 5_242_880),    # 31 steps needed (prime): 16 epochs of 2, not 1 epoch of 31
])
def test_fit_ppo_runs_the_budget_within_five_percent_of_its_training_steps(budget, num_envs, batch_size, num_evals,
                                                                           env_steps):
    fitted = brax_peers.fit_ppo(brax_peers.PUBLISHED["ppo"], budget)
    per_step = brax_peers.ppo_env_steps_per_training_step(fitted)
    assert (fitted["num_envs"], fitted["batch_size"], fitted["num_evals"]) == (num_envs, batch_size, num_evals)
    assert brax_peers.ppo_planned_env_steps(fitted, budget) == env_steps
    assert budget <= env_steps <= 1.05 * math.ceil(budget / per_step) * per_step
    assert fitted["batch_size"] * fitted["num_minibatches"] % fitted["num_envs"] == 0  # brax asserts it
    assert {k: v for k, v in fitted.items() if k not in ("num_envs", "batch_size", "num_evals")} == {
        k: v for k, v in brax_peers.PUBLISHED["ppo"].items() if k not in ("num_envs", "batch_size", "num_evals")}


def test_brax_published_ppo_evals_would_overrun_a_2e6_budget():
    # 19 epochs of at least one training step of 163 840 env steps each.
    assert brax_peers.ppo_planned_env_steps(brax_peers.PUBLISHED["ppo"], 2_000_000) == 19 * 163_840


def test_fit_sac_caps_min_replay_at_half_the_budget():
    assert brax_peers.fit_sac(brax_peers.PUBLISHED["sac"], 5_000)["min_replay_size"] == 2_500
    assert brax_peers.fit_sac(brax_peers.PUBLISHED["sac"], 200_000) == brax_peers.PUBLISHED["sac"]


def test_set_parses_literals_and_refuses_unknown_keywords():
    assert brax_peers.parse_overrides(["ppo.learning_rate=1e-3", "ppo.normalize_observations=False"], ("ppo",)) == {
        "ppo": {"learning_rate": 1e-3, "normalize_observations": False}}
    with pytest.raises(Exception, match="not a keyword of brax's sac.train"):
        brax_peers.parse_overrides(["sac.no_such_keyword=1"], ("sac",))


def stub_ppo(environment, progress_fn, **kwargs):
    """brax's `ppo.train` contract without training: two evaluations, a policy of constant +1."""
    stub_ppo.kwargs = kwargs
    assert environment.action_size == 1
    progress_fn(0, {"eval/episode_reward": -1200.0, "eval/avg_episode_length": 200.0, "eval/episode_success": 0.5})
    progress_fn(1280, {"eval/episode_reward": -900.0, "eval/avg_episode_length": 200.0, "eval/episode_success": 1.0})

    def make_policy(params, deterministic=False):
        return lambda obs, key: (jnp.ones((obs.shape[0], 1)) * params["scale"], {})

    return make_policy, {"scale": jnp.float32(1.0)}, {}


def test_entry_of_a_stubbed_trainer(tmp_path, monkeypatch):
    monkeypatch.setitem(brax_peers.TRAINERS, "ppo", stub_ppo)
    returned = brax_peers.main(["--algos", "ppo", "--env", "pendulum", "--budget-env-steps", "1000",
                                "--eval-episodes", "4", "--seed", "3", "--out", str(tmp_path)])
    path = tmp_path / f"brax_peers_ppo_pendulum_{record.device_class(jax.devices()[0].device_kind)}.json"
    saved = json.loads(path.read_text())
    assert record.validate(saved, path.name) == []
    assert saved["device"] == jax.devices()[0].device_kind and saved["kind"] == "brax_peers"
    assert saved["command"].startswith("python -m bench.brax_peers --algos ppo --env pendulum")
    entry = saved["data"]
    assert entry == json.loads(json.dumps(returned["ppo_pendulum"]))
    run = entry["settings"]["run"]
    assert stub_ppo.kwargs == run  # as recorded, no network factory for PPO
    assert (run["num_timesteps"], run["episode_length"], run["seed"], run["deterministic_eval"]) == (1000, 200, 3, True)
    assert entry["settings"]["published"] == brax_peers.PUBLISHED["ppo"]
    assert entry["brax"] == "0.14.2"
    assert [p["env_steps"] for p in entry["curve"]] == [0, 1280] and entry["env_steps"] == 1280
    assert [p["eval_success"] for p in entry["curve"]] == [0.5, 1.0]
    assert entry["first_eval_at_95"] == {"env_steps": 1280, "wall_s": entry["curve"][1]["wall_s"]}
    assert entry["env_steps_per_s"] == pytest.approx(1280 / entry["wall_s"])
    # Our evaluation under brax's +1, i.e. our torque +2, against make_evaluate of the torque itself.
    env = envs_mjx.make("pendulum")
    reference = jax.jit(make_evaluate(AutoReset(env), lambda _, obs: jnp.full((obs.shape[0], 1), 2.0), 4, 1))(
        None, jax.random.key(3 + brax_peers.EVAL_SEED_OFFSET))
    assert (entry["eval"]["episodes"], entry["eval"]["seed"]) == (4, 1003)
    assert entry["eval"]["mean_return"] == pytest.approx(float(reference.mean_return), rel=1e-6)
    assert entry["flag_rate"] == entry["eval"]["success_rate"] == pytest.approx(float(reference.success_rate))
    assert entry["headline_met"] == (entry["flag_rate"] >= 0.95)
