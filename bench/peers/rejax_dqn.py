"""rejax 0.1.3 DQN on a gymnax env: what `rejax_cartpole.py` and `rejax_acrobot.py` share.

Run those scripts with the peer venv (see bench/peers/README.md), never the project's environment.
Each prints ONE JSON line on stdout (schema in bench/peers/README.md); progress goes to stderr.

Timing: the whole training run (rejax's `algo.train`, evaluations inside it) is one jitted
program. `jax.jit(algo.train).lower(rng)` is timed as lower_s and `.compile()` as compile_s
(`compile_s` in the output is their sum, trace included, as ours counts it); one call of the
compiled executable, until its outputs are ready, is timed as train_s. The evaluations run inside
the compiled program, so train_s includes them; their cost is estimated apart (one compiled eval
call timed after training, times the number of evaluations) and reported as extra fields.

`--cache-dir DIR` turns on JAX's persistent compilation cache in DIR with the settings
jaxrl-robots uses (`jaxrl_robots.run.enable_compilation_cache`: no minimum compile time, no entry
size floor), so an empty DIR is a cold compile and a second run on it a warm one; `cache_hit` says
whether the training program came from the cache. Without it the script leaves JAX's cache off.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

# rejax's own eval callback plays 128 episodes; it acts with epsilon 0.005. We keep the 128
# episodes but act greedily (argmax Q), so the curve is the greedy return.
DEFAULT_EVAL_EPISODES = 128
CACHE_HIT_EVENT = "/jax/compilation_cache/cache_hits"
CACHE_REQUEST_EVENT = "/jax/compilation_cache/compile_requests_use_cache"


def versions() -> dict:
    import importlib.metadata as md

    out = {}
    for name in ("rejax", "gymnax", "jax", "jaxlib", "flax", "optax", "distrax", "tfp-nightly"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = None
    return out


def enable_cache(path: str | None) -> dict:
    """JAX's persistent compilation cache in `path` as jaxrl-robots sets it; returns the counts of
    cache events that the compiles after this call add to."""
    counts = {CACHE_HIT_EVENT: 0, CACHE_REQUEST_EVENT: 0}
    if path is not None:
        jax.config.update("jax_compilation_cache_dir", path)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)

    def listen(event: str, **_) -> None:
        if event in counts:
            counts[event] += 1

    jax.monitoring.register_event_listener(listen)
    return counts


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


def parser(description: str, config: dict) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--total-env-steps",
        type=int,
        default=config["total_timesteps"],
        help=f"rejax total_timesteps (the config's: {config['total_timesteps']}). NOTE: the epsilon schedule is "
        "exploration_fraction * total_timesteps, so a smaller budget also explores for less.",
    )
    p.add_argument("--num-envs", type=int, default=config["num_envs"])
    p.add_argument("--eval-freq", type=int, default=config["eval_freq"])
    p.add_argument("--eval-episodes", type=int, default=DEFAULT_EVAL_EPISODES)
    p.add_argument("--cache-dir", default=None, help="JAX persistent compilation cache folder (default: off)")
    return p


def run(config: dict, env_label: str, target_return: float, args: argparse.Namespace) -> dict:
    """Train rejax's DQN with `config` (and `args`), print and return the JSON record."""
    counts = enable_cache(args.cache_dir)
    from rejax import DQN

    config = dict(config)
    config["agent_kwargs"] = dict(config["agent_kwargs"])
    config.update(total_timesteps=args.total_env_steps, num_envs=args.num_envs, eval_freq=args.eval_freq)
    algo = DQN.create(**config)
    algo = algo.replace(eval_callback=make_greedy_eval_callback(args.eval_episodes))

    rng = jax.random.PRNGKey(args.seed)

    t0 = time.perf_counter()
    lowered = jax.jit(algo.train).lower(rng)
    lower_s = time.perf_counter() - t0
    before = dict(counts)
    compiled = lowered.compile()
    compile_s = time.perf_counter() - t0
    hits = counts[CACHE_HIT_EVENT] - before[CACHE_HIT_EVENT]
    requests = counts[CACHE_REQUEST_EVENT] - before[CACHE_REQUEST_EVENT]
    print(f"[rejax] compiled in {compile_s:.2f}s (lower {lower_s:.2f}s, cache hit: {0 < hits == requests})",
          file=sys.stderr)

    train_start = time.perf_counter()
    ts, eval_returns = compiled(rng)
    jax.block_until_ready((ts, eval_returns))
    train_s = time.perf_counter() - train_start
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

    steps_to_target = next((s for s, r in curve if r >= target_return), None)
    # The moment the run reached the target on this process's clock (a pro-rata share of the one
    # compiled run, which always trains the full budget).
    target_at = None if steps_to_target is None else train_start + train_s * steps_to_target / total_env_steps
    time_to_target_s = None if target_at is None else target_at - t0

    # Cost of one evaluation (already compiled by a warm-up call), to tell how much of train_s
    # the in-program evaluations take.
    eval_fn = jax.jit(lambda ts, rng: algo.eval_callback(algo, ts, rng))
    jax.block_until_ready(eval_fn(ts, rng))
    reps = 3
    e0 = time.perf_counter()
    for i in range(reps):
        jax.block_until_ready(eval_fn(ts, jax.random.fold_in(rng, i)))
    one_eval_s = (time.perf_counter() - e0) / reps
    eval_s_est = one_eval_s * len(curve)
    train_excl_eval = max(train_s - eval_s_est, 1e-9)

    result = {
        "impl": "rejax 0.1.3 DQN",
        "seed": args.seed,
        "target_return": target_return,
        "total_env_steps": total_env_steps,
        "lower_s": lower_s,
        "compile_s": compile_s,
        "cache_dir": args.cache_dir,
        "cache_hit": 0 < hits == requests,
        "train_s": train_s,
        "env_steps_per_s": total_env_steps / train_s,
        "curve": curve,
        "steps_to_target": steps_to_target,
        "time_to_target_s": time_to_target_s,
        "device": jax.devices()[0].device_kind,
        "jax": jax.__version__,
        # extras (not part of the shared schema)
        "num_envs": args.num_envs,
        "eval_freq": args.eval_freq,
        "eval_episodes": args.eval_episodes,
        "eval_policy": "greedy argmax Q",
        "eval_s_est": eval_s_est,
        "time_to_target_excl_eval_s": (
            None if steps_to_target is None else compile_s + train_excl_eval * steps_to_target / total_env_steps
        ),
        "config": {k: v for k, v in config.items() if k != "env"} | {"env": f"gymnax {env_label}"},
        "versions": versions(),
    }
    if target_return == 500.0:  # the keys bench/cartpole_vs_peers.py reads
        result["steps_to_500"], result["time_to_500_s"] = steps_to_target, time_to_target_s
        result["time_to_500_excl_eval_s"] = result["time_to_target_excl_eval_s"]
    # Seconds from the target to this line: the caller subtracts them from the process's wall time
    # to get the time from process start to the target.
    result["after_target_s"] = None if target_at is None else time.perf_counter() - target_at
    print(json.dumps(result), flush=True)
    return result
