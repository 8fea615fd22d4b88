"""A short Double DQN run on an easy Panda reaching setting learns measurably (greedy success rises).

The setting is easier than the headline experiment (5 cm tolerance, targets within 20 deg of the
pose, 2 deg steps, 50-step timeout) so that a CPU run of seconds shows learning; the headline
setting is measured in bench/ and docs/results.md, not here. The observation is the headline's
"jacobian" one (25 inputs): with the paper's 9 this run's greedy success rose by only 0.00-0.09 over
seeds 0-5 (2-core CPU), the same size as the untrained policies' spread (0.07-0.19), so
a check on it passed or failed with the seed and the CPU's floating point.
"""

import jax
import numpy as np
import pytest

from jaxrl_robots import config
from jaxrl_robots.run import build

EASY = [
    'env.params.observation="jacobian"',
    "env.params.tolerance_m=0.05",
    "env.params.target_span_deg=20.0",
    "env.params.omega_deg=2.0",
    "env.params.timeout_steps=50",
    "env.params.min_target_distance_m=0.06",
    "train.num_envs=32",
    "train.total_env_steps=72000",
    "train.chunk_env_steps=72000",
    "train.learning_starts=3200",
    "replay.capacity=50000",
    "replay.win_capacity=10000",
    "replay.batch_size=128",
    "agent.lr=1e-3",
    "agent.gamma=0.95",
    "agent.target_period=200",
    "explore.eps_decay_steps=36000",
    # One greedy episode in each of 400 envs: with one episode per env the evaluation compiles no
    # restart (a Panda reset, eight candidate targets each a kinematic chain, is its dearest part).
    "train.eval_envs=400",
    "train.eval_episodes=1",
]


@pytest.fixture(scope="module")
def before_and_after():
    cfg = config.load(None, EASY)
    trainer, hparams = build(cfg)
    state = jax.jit(trainer.init)(jax.random.key(0), hparams)
    evaluate = jax.jit(trainer.evaluate)
    eval_key = jax.random.key(123)
    before = evaluate(state.agent, eval_key)
    # The chunk's training alone (`run_chunk` less its own greedy evaluation, which would compile
    # a second evaluation program): its sums hold the chunk's updates and episodes.
    state, sums, _ = jax.jit(trainer.run_iterations)(state, hparams)
    after = evaluate(state.agent, eval_key)
    return before, after, sums


def test_short_panda_run_raises_greedy_success(before_and_after):
    before, after, _ = before_and_after
    assert float(after.episodes) == float(before.episodes) == 400.0
    # Measured, seeds 0-3: 0.13-0.15 before, 0.69-0.85 after (seed 0: 0.15, 0.79; 400 episodes each).
    assert float(after.success_rate) >= 0.6
    assert float(after.success_rate) >= float(before.success_rate) + 0.4


def test_short_panda_run_trained(before_and_after):
    _, _, sums = before_and_after
    assert float(sums["updates"]) > 2000
    assert float(sums["episodes"]) > 1000


# The co-author's setting (experiments/panda_ddqn_paper.toml) with every episode from the home pose
# (his code's start; the experiment carries the pose over, the paper's text), and a shorter,
# faster-deciding learner: 32 envs, 320 k env steps, epsilon down over 64 k.
PAPER_SHORT = [
    'env.params.start="home"',
    "train.num_envs=32",
    "train.total_env_steps=320000",
    "train.chunk_env_steps=64000",
    "train.learning_starts=2000",
    "train.eval_envs=2",
    "train.stop_train_success=0",
    "explore.eps_decay_steps=64000",
    "agent.target_period=100",
    "agent.lr=2e-3",
    "agent.gamma=0.95",
    "replay.capacity=100000",
    "replay.win_capacity=20000",
    "replay.batch_size=128",
]


def test_short_run_in_the_authors_setting_raises_training_window_success():
    trainer, hparams = build(config.load("experiments/panda_ddqn_paper.toml", PAPER_SHORT))
    # The seeds one after another through one compiled program (each its own run, as a member of
    # `sweep.train_seeds` is): unbatched, the program compiles and runs faster on a CPU than
    # vmapped over the seeds.
    train = jax.jit(trainer.train)
    windows = [np.asarray(train(jax.random.key(seed), hparams)[1]["train_window_success"]) for seed in (0, 1, 2)]
    first = [float(w[0]) for w in windows]
    last = [float(w[-1]) for w in windows]
    # Measured (2-core CPU): first chunk 0.26 / 0.27 / 0.09, last 0.49 / 0.83 / 0.61 (seeds 3-5:
    # 0.13 / 0.43 / 0.14, then 0.95 / 0.84 / 0.40); a random policy's window is 0.16 here
    # (docs/envs.md). The mean over three seeds, so that one slow seed does not decide it.
    assert sum(last) / 3 >= 0.4
    assert sum(last) / 3 >= sum(first) / 3 + 0.25
