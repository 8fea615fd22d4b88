"""Stable-Baselines3 2.9.2 DQN on gymnasium CartPole-v1 with rl-zoo3's tuned hyper-parameters.

Run with the peer venv (see bench/peers/README.md), never the project's environment:

    bench/.venv-peers/bin/python bench/peers/sb3_cartpole.py --seed 0

Prints ONE JSON line on stdout (schema in bench/peers/README.md). Progress goes to stderr.

Timing: the clock starts just before the DQN model is constructed (torch and SB3 already
imported) and stops when `learn` returns. A callback evaluates the greedy (deterministic) policy
every --eval-freq env steps, and once at step 0, on --eval-episodes episodes of a separate
CartPole-v1; the evaluation wall time is accumulated and subtracted from every reported time.
By default the run stops at the first evaluation with mean return >= 500 (--no-early-stop trains
the whole budget). There is no compile step: compile_s is 0.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import DQN
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

# rl-zoo3 2.9.2, rl_zoo3/hyperparams/dqn.yml, entry `CartPole-v1` (marked "Almost Tuned"):
#   n_timesteps: 5e4, policy: MlpPolicy, learning_rate: 2.3e-3, batch_size: 64,
#   buffer_size: 100000, learning_starts: 1000, gamma: 0.99, target_update_interval: 10,
#   train_freq: 256, gradient_steps: 128, exploration_fraction: 0.16,
#   exploration_final_eps: 0.04, policy_kwargs: dict(net_arch=[256, 256])
# Everything else is SB3's DQN default (e.g. max_grad_norm 10, tau 1.0, Adam). rl-zoo3 uses one env.
ZOO_N_TIMESTEPS = 50_000
ZOO_DQN_KWARGS = {
    "policy": "MlpPolicy",
    "learning_rate": 2.3e-3,
    "batch_size": 64,
    "buffer_size": 100_000,
    "learning_starts": 1000,
    "gamma": 0.99,
    "target_update_interval": 10,
    "train_freq": 256,
    "gradient_steps": 128,
    "exploration_fraction": 0.16,
    "exploration_final_eps": 0.04,
    "policy_kwargs": {"net_arch": [256, 256]},
}


def _versions() -> dict:
    import importlib.metadata as md

    out = {}
    for name in ("stable-baselines3", "torch", "gymnasium", "numpy"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = None
    return out


class GreedyEvalCallback(BaseCallback):
    """Greedy evaluation every `eval_freq` env steps; its wall time is accumulated in `eval_s`."""

    def __init__(self, eval_env, eval_freq: int, n_episodes: int, threshold: float, early_stop: bool):
        super().__init__()
        self.eval_env = eval_env
        self.eval_freq = eval_freq
        self.n_episodes = n_episodes
        self.threshold = threshold
        self.early_stop = early_stop
        self.next_eval = eval_freq
        self.eval_s = 0.0
        self.curve: list[list[float]] = []
        self.hit_step: int | None = None
        self.hit_wall: float | None = None  # perf_counter() at the start of the hitting eval
        self.hit_eval_s_before: float = 0.0  # eval time accumulated before the hitting eval

    def _evaluate(self) -> bool:
        t_start = time.perf_counter()
        eval_s_before = self.eval_s
        returns, _ = evaluate_policy(
            self.model,
            self.eval_env,
            n_eval_episodes=self.n_episodes,
            deterministic=True,
            return_episode_rewards=True,
        )
        mean = float(np.mean(returns))
        self.eval_s += time.perf_counter() - t_start
        step = int(self.num_timesteps)
        self.curve.append([step, round(mean, 3)])
        print(f"[sb3] step {step}: greedy mean return {mean:.1f}", file=sys.stderr)
        if mean >= self.threshold and self.hit_step is None:
            self.hit_step = step
            self.hit_wall = t_start
            self.hit_eval_s_before = eval_s_before
            return not self.early_stop
        return True

    def _on_training_start(self) -> None:
        self._evaluate()

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.next_eval:
            self.next_eval += self.eval_freq
            return self._evaluate()
        return True


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--total-env-steps",
        type=int,
        default=ZOO_N_TIMESTEPS,
        help="learn() budget (rl-zoo3: 50000). NOTE: SB3's epsilon schedule is "
        "exploration_fraction * this budget, so a smaller budget also explores for less.",
    )
    p.add_argument("--num-envs", type=int, default=1, help="rl-zoo3 uses 1")
    p.add_argument("--eval-freq", type=int, default=2500)
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--no-early-stop", action="store_true", help="train the whole budget")
    p.add_argument(
        "--torch-threads",
        type=int,
        default=0,
        help="torch.set_num_threads(N) if N > 0; default 0 leaves torch's own default (recorded)",
    )
    args = p.parse_args(argv)
    if args.torch_threads > 0:
        torch.set_num_threads(args.torch_threads)

    env = make_vec_env("CartPole-v1", n_envs=args.num_envs, seed=args.seed)
    eval_env = make_vec_env("CartPole-v1", n_envs=1, seed=args.seed + 10_000)
    callback = GreedyEvalCallback(
        eval_env, args.eval_freq, args.eval_episodes, threshold=500.0, early_stop=not args.no_early_stop
    )

    t0 = time.perf_counter()
    model = DQN(env=env, seed=args.seed, verbose=0, **ZOO_DQN_KWARGS)
    model.learn(total_timesteps=args.total_env_steps, callback=callback)
    t_end = time.perf_counter()

    train_s = (t_end - t0) - callback.eval_s
    total_env_steps = int(model.num_timesteps)
    time_to_500_s = None
    if callback.hit_step is not None:
        time_to_500_s = (callback.hit_wall - t0) - callback.hit_eval_s_before
    print(f"[sb3] {total_env_steps} steps in {train_s:.2f}s (+{callback.eval_s:.2f}s eval)", file=sys.stderr)

    result = {
        "impl": "sb3 2.9.2 DQN",
        "seed": args.seed,
        "total_env_steps": total_env_steps,
        "compile_s": 0.0,
        "train_s": train_s,
        "env_steps_per_s": total_env_steps / train_s,
        "curve": callback.curve,
        "steps_to_500": callback.hit_step,
        "time_to_500_s": time_to_500_s,
        "device": str(model.device),
        "jax": None,
        # extras (not part of the shared schema)
        "num_envs": args.num_envs,
        "eval_freq": args.eval_freq,
        "eval_episodes": args.eval_episodes,
        "eval_policy": "deterministic (argmax Q)",
        "eval_s": callback.eval_s,
        "early_stop": not args.no_early_stop,
        "budget_env_steps": args.total_env_steps,
        "torch_num_threads": torch.get_num_threads(),
        "hyperparams": {"n_timesteps": ZOO_N_TIMESTEPS, **ZOO_DQN_KWARGS},
        "hyperparams_source": "rl-zoo3 2.9.2 rl_zoo3/hyperparams/dqn.yml CartPole-v1",
        "gymnasium_env": gym.spec("CartPole-v1").id,
        "versions": _versions(),
    }
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
