"""The training-window success (seeds/000 Fig. 2: the share of the last K training episodes that
succeeded): the ring buffer against a plain numpy list, the chunk statistics against a Python loop,
and a run's window against its own episode counts."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxrl_robots import config, loop, run
from jaxrl_robots.run import build


def _reference(outcomes: list[float], size: int) -> tuple[np.ndarray, float]:
    """The ring (K,) with run episode e in slot e % K, and the share of the last K that succeeded."""
    ring = np.zeros(size, np.float32)
    for e, outcome in enumerate(outcomes):
        ring[e % size] = outcome
    last = outcomes[-size:]
    return ring, (float(np.mean(last)) if last else 0.0)


@pytest.mark.parametrize("num_envs, size", [(7, 5), (3, 10), (16, 4)])
def test_push_episodes_matches_a_numpy_list_in_env_order(num_envs, size):
    rng = np.random.default_rng(num_envs)
    window = loop.init_episode_window(size)
    push = jax.jit(loop.push_episodes)
    outcomes: list[float] = []
    for _ in range(40):
        done = rng.random(num_envs) < rng.choice([0.1, 0.5, 1.0])  # some iterations end more than K episodes
        success = rng.random(num_envs) < 0.4
        window = push(window, jnp.asarray(done), jnp.asarray(success))
        outcomes += [float(s) for d, s in zip(done, success, strict=True) if d]
        ring, share = _reference(outcomes, size)
        np.testing.assert_array_equal(np.asarray(window.success), ring)
        assert int(window.episodes) == len(outcomes)
        np.testing.assert_allclose(float(loop.window_success(window)), share, rtol=1e-6)
        assert bool(loop.window_full(window)) == (len(outcomes) >= size)


def test_window_statistics_match_a_python_loop():
    success = np.array([0.5, 0.99, 0.97, 0.98, 1.0, 0.9], np.float32)
    full = np.array([False, False, True, True, True, True])
    episodes = np.array([10, 20, 100, 130, 170, 200], np.int32)
    window = {"success": jnp.asarray(success), "full": jnp.asarray(full), "episodes": jnp.asarray(episodes)}
    stats = loop.window_statistics(window, jnp.int32(50), 4, 0.98)
    first = next(i for i in range(6) if full[i] and success[i] >= 0.98 - 1e-5)
    assert first == 3  # 0.99 came before the window was full
    assert float(stats["window_success"]) == pytest.approx(0.9)
    assert float(stats["window_peak"]) == pytest.approx(1.0)
    assert float(stats["window_reached_episodes"]) == 130.0
    assert float(stats["window_reached_env_steps"]) == (50 + first + 1) * 4
    off = loop.window_statistics(window, jnp.int32(50), 4, 0.0)
    assert float(off["window_reached_episodes"]) == -1.0 and float(off["window_reached_env_steps"]) == -1.0


def test_window_statistics_before_a_full_window():
    window = {"success": jnp.asarray([1.0, 1.0]), "full": jnp.asarray([False, False]), "episodes": jnp.asarray([1, 2])}
    stats = loop.window_statistics(window, jnp.int32(0), 1, 0.5)
    assert float(stats["window_peak"]) == -1.0 and float(stats["window_reached_episodes"]) == -1.0


def test_a_chunk_counts_every_ended_episode_into_the_window():
    cfg = config.load(None, ["env.name=cartpole", "agent.hidden=[16]", "replay.capacity=2000", "replay.batch_size=32",
                             "train.num_envs=8", "train.total_env_steps=800", "train.chunk_env_steps=400",
                             "train.learning_starts=0", "train.eval_envs=2", "train.eval_episodes=1",
                             "train.train_window=7"])
    trainer, hparams = build(cfg)
    state = jax.jit(trainer.init)(jax.random.key(0), hparams)
    state, sums, _ = jax.jit(trainer.run_iterations)(state, hparams)
    assert int(state.episode_window.episodes) == int(sums["episodes"]) > 7
    assert float(sums["window_success"]) == pytest.approx(float(loop.window_success(state.episode_window)))


def test_runner_stops_on_the_training_window_and_records_the_crossing(tmp_path):
    # The authors' Panda setting, untrained (learning starts after the run): about one episode in
    # seven succeeds, so a full window of 5 soon holds one success (0.2).
    overrides = ["train.num_envs=16", "train.chunk_env_steps=16000", "train.total_env_steps=48000",
                 "train.learning_starts=100000", "train.eval_envs=2", "train.train_window=5",
                 "train.stop_train_success=0.2", "replay.capacity=1000", "replay.win_capacity=1000"]
    summary = run.train(config.load("experiments/panda_ddqn_paper.toml", overrides), tmp_path / "run", progress=False)
    rows = run.read_metrics(tmp_path / "run")
    assert len(rows) < 3 and summary["stopped_early"]
    reached = rows[-1]
    assert reached["train_window_peak"] >= 0.2 and 5 <= reached["train_window_reached_episodes"]
    assert reached["train_window_reached_episodes"] <= sum(r["episodes"] for r in rows)
    assert summary["train_window_reached"]["episodes"] == reached["train_window_reached_episodes"]
    assert summary["train_window_reached"]["env_steps"] <= reached["env_steps"]
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["final_train_window_success"] is not None


def test_train_window_settings_are_range_checked():
    with pytest.raises(config.ConfigError, match="train.train_window"):
        config.load(None, ["train.train_window=0"])
    with pytest.raises(config.ConfigError, match="train.stop_train_success"):
        config.load(None, ["train.stop_train_success=1.5"])
