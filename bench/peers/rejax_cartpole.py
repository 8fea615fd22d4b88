"""rejax 0.1.3 DQN on gymnax CartPole-v1 with rejax's published CartPole DQN config.

Run with the peer venv (see bench/peers/README.md), never the project's environment:

    bench/.venv-peers/bin/python bench/peers/rejax_cartpole.py --seed 0

Prints ONE JSON line on stdout (schema in bench/peers/README.md). Progress goes to stderr.

Timing: the whole training run (rejax's `algo.train`, evaluations inside it) is one jitted
program. `jax.jit(algo.train).lower(rng).compile()` is timed as compile_s; one call of the
compiled executable, until its outputs are ready, is timed as train_s. The evaluations run inside
the compiled program, so train_s includes them; their cost is estimated apart (one compiled eval
call timed after training, times the number of evaluations) and reported as extra fields.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

# rejax's published CartPole-v1 DQN hyper-parameters: `dqn:` in configs/gymnax/cartpole.yaml of
# the rejax repository (github.com/keraJLi/rejax), the config set that matches rejax 0.1.3's field
# names (num_epochs, polyak). The yaml is not shipped in the wheel, so it is written out here.
# target_update_freq is commented out in the yaml, so rejax's default (1: a polyak update every
# train iteration) applies.
PUBLISHED_DQN_CONFIG = {
    "env": "CartPole-v1",
    "agent": "DuelingQNetwork",
    "agent_kwargs": {"activation": "swish"},
    "num_envs": 10,
    "buffer_size": 50_000,
    "fill_buffer": 5_000,
    "batch_size": 100,
    "max_grad_norm": 10,
    "learning_rate": 0.001,
    "num_epochs": 5,
    "total_timesteps": 100_000,
    "eval_freq": 2_500,
    "polyak": 0.98,
    "eps_start": 1,
    "eps_end": 0.05,
    "exploration_fraction": 0.5,
    "gamma": 0.99,
    "ddqn": True,
    "normalize_observations": False,
}

# rejax's own eval callback plays 128 episodes; it acts with epsilon 0.005. We keep the 128
# episodes but act greedily (argmax Q), so the curve is the greedy return.
DEFAULT_EVAL_EPISODES = 128


def _versions() -> dict:
    import importlib.metadata as md

    out = {}
    for name in ("rejax", "gymnax", "jax", "jaxlib", "flax", "optax", "distrax", "tfp-nightly"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = None
    return out


def make_greedy_eval_callback(num_episodes: int):
    from rejax.evaluate import evaluate

    def eval_callback(algo, ts, rng):
        def act(obs, rng):
            if getattr(algo, "normalize_observations", False):
                obs = algo.normalize_obs(ts.obs_rms_state, obs)
            q = algo.agent.apply(ts.q_ts.params, obs[None])
            return jnp.argmax(q, axis=-1)[0]

        max_steps = algo.env_params.max_steps_in_episode
        lengths, returns = evaluate(act, rng, algo.env, algo.env_params, num_episodes, max_steps)
        return returns.mean()

    return eval_callback


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--total-env-steps",
        type=int,
        default=PUBLISHED_DQN_CONFIG["total_timesteps"],
        help="rejax total_timesteps (published: 100000). NOTE: the epsilon schedule is "
        "exploration_fraction * total_timesteps, so a smaller budget also explores for less.",
    )
    p.add_argument("--num-envs", type=int, default=PUBLISHED_DQN_CONFIG["num_envs"])
    p.add_argument("--eval-freq", type=int, default=PUBLISHED_DQN_CONFIG["eval_freq"])
    p.add_argument("--eval-episodes", type=int, default=DEFAULT_EVAL_EPISODES)
    args = p.parse_args(argv)

    from rejax import DQN

    config = dict(PUBLISHED_DQN_CONFIG)
    config["agent_kwargs"] = dict(config["agent_kwargs"])
    config.update(total_timesteps=args.total_env_steps, num_envs=args.num_envs, eval_freq=args.eval_freq)
    algo = DQN.create(**config)
    algo = algo.replace(eval_callback=make_greedy_eval_callback(args.eval_episodes))

    rng = jax.random.PRNGKey(args.seed)

    t0 = time.perf_counter()
    compiled = jax.jit(algo.train).lower(rng).compile()
    compile_s = time.perf_counter() - t0
    print(f"[rejax] compiled in {compile_s:.2f}s", file=sys.stderr)

    t0 = time.perf_counter()
    ts, eval_returns = compiled(rng)
    jax.block_until_ready((ts, eval_returns))
    train_s = time.perf_counter() - t0
    print(f"[rejax] trained in {train_s:.2f}s", file=sys.stderr)

    # Env steps at each evaluation: rejax runs ceil(eval_freq / num_envs) iterations of num_envs
    # steps between evaluations, ceil(total_timesteps / eval_freq) times, after one at step 0.
    steps_per_eval = int(np.ceil(args.eval_freq / args.num_envs)) * args.num_envs
    num_evals = int(np.ceil(args.total_env_steps / args.eval_freq))
    total_env_steps = steps_per_eval * num_evals
    assert int(ts.global_step) == total_env_steps, (int(ts.global_step), total_env_steps)
    eval_returns = np.asarray(eval_returns, dtype=float)
    eval_steps = [0] + [steps_per_eval * (i + 1) for i in range(num_evals)]
    assert len(eval_returns) == len(eval_steps)
    curve = [[s, round(float(r), 3)] for s, r in zip(eval_steps, eval_returns, strict=True)]

    steps_to_500 = next((s for s, r in curve if r >= 500.0), None)
    time_to_500_s = None if steps_to_500 is None else compile_s + train_s * steps_to_500 / total_env_steps

    # Cost of one evaluation (already compiled by a warm-up call), to tell how much of train_s
    # the in-program evaluations take.
    eval_fn = jax.jit(lambda ts, rng: algo.eval_callback(algo, ts, rng))
    jax.block_until_ready(eval_fn(ts, rng))
    reps = 3
    t0 = time.perf_counter()
    for i in range(reps):
        jax.block_until_ready(eval_fn(ts, jax.random.fold_in(rng, i)))
    one_eval_s = (time.perf_counter() - t0) / reps
    eval_s_est = one_eval_s * len(curve)
    train_excl_eval = max(train_s - eval_s_est, 1e-9)

    result = {
        "impl": "rejax 0.1.3 DQN",
        "seed": args.seed,
        "total_env_steps": total_env_steps,
        "compile_s": compile_s,
        "train_s": train_s,
        "env_steps_per_s": total_env_steps / train_s,
        "curve": curve,
        "steps_to_500": steps_to_500,
        "time_to_500_s": time_to_500_s,
        "device": jax.devices()[0].device_kind,
        "jax": jax.__version__,
        # extras (not part of the shared schema)
        "num_envs": args.num_envs,
        "eval_freq": args.eval_freq,
        "eval_episodes": args.eval_episodes,
        "eval_policy": "greedy argmax Q",
        "eval_s_est": eval_s_est,
        "time_to_500_excl_eval_s": (
            None if steps_to_500 is None else compile_s + train_excl_eval * steps_to_500 / total_env_steps
        ),
        "config": {k: v for k, v in config.items() if k != "env"} | {"env": "gymnax CartPole-v1"},
        "versions": _versions(),
    }
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
