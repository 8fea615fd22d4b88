"""brax's own SAC and PPO on an env of ours, as peers of our learners, judged by our greedy evaluation.

    python -m bench brax [--algos sac,ppo] [--env balancer] [--budget-env-steps N] [--seed 0]
                         [--eval-episodes 100] [--set ppo.learning_rate=1e-3 ...] [--out DIR]

For each algo, `brax.training.agents.<algo>.train` on `envs_mjx.brax_compat.to_brax(envs_mjx.make(env))`
inside `jax_compat_for_brax_trainers()` (brax 0.14.2 on our jax), with `episode_length =
env.spec.max_steps` (the balancer's 1500 steps, 30 s), brax's published settings for a comparable
small task (below) and a budget of env steps (default: PPO 2e6, SAC 2e5; `--budget-env-steps`
sets it for every algo). brax's `progress_fn` records each of brax's evaluations: env steps, wall
seconds since this algo's run began, brax's eval reward and, where the env reports `success`, its
greedy flag rate on brax's `num_eval_envs` episodes. After training, OUR greedy evaluation of the
returned policy (`jaxrl_robots.evaluate.make_evaluate` on `AutoReset(env)`: `--eval-episodes`
episodes at once, one per env, seed `seed + 1000` as experiments/balancer_ddpg.toml's
`eval.seed_offset`; brax's action a in [-1, 1] mapped onto our Box as `to_brax` maps it,
`our_action`) gives the flag rate (`success_rate`), so a peer is judged as our DDPG is (its headline:
the flag in at least 95 of 100 greedy episodes).

Settings (`PUBLISHED`; `--set ALGO.NAME=VALUE` overrides any keyword of that trainer, a Python literal):

  ppo   brax's `notebooks/training.ipynb`, its `train_fn` table, entry `inverted_pendulum` (the
        balancing task of brax's table, and the one sized for a 2e6-step budget): reward_scaling
        10, normalize_observations, unroll_length 5, num_minibatches 32, num_updates_per_batch 4,
        discounting 0.97, learning_rate 3e-4, entropy_cost 1e-2, num_envs 2048, batch_size 1024,
        num_evals 20; brax's default networks (policy 4 x 32, value 5 x 256, swish).
  sac   mujoco_playground's `config/dm_control_suite_params.py`, `brax_sac_config` (the brax team's
        setting of brax's SAC for the DM Control suite's small tasks, CartpoleBalance among them):
        reward_scaling 1, normalize_observations, discounting 0.99, learning_rate 1e-3, num_envs
        128, batch_size 512, grad_updates_per_step 8, max_replay_size 4 * 1048576, min_replay_size
        8192, num_evals 10, Q networks with layer norm; its `num_resets_per_eval` = 10 is not a
        keyword of brax 0.14.2's `sac.train`, so it is left out. brax's notebook has SAC only for
        locomotion (hopper, walker2d: reward_scaling 30, discounting 0.997), tuned for rewards of
        about 1 a step; the balancer's are 1 to 20 a step with a 2000 flag bonus.
  both  ours: `num_timesteps` = the budget, `episode_length` = env.spec.max_steps, `seed` = --seed
        (brax's tables use 1), `deterministic_eval` = True (brax's evaluations report the greedy
        policy, as our in-run evaluations do; it changes no training), `num_eval_envs` = 128 (brax's
        default, written out).

Fitting the budget (`fit_ppo`, `fit_sac`; the settings actually passed are recorded as `run`):
brax's PPO runs `num_evals - 1` epochs of equally many training steps of `batch_size *
num_minibatches * unroll_length` env steps each (163 840 for the table's), rounding up, and asserts
`batch_size * num_minibatches % num_envs == 0` and that the run reached `num_timesteps`. So
`fit_ppo` halves `num_envs` and `batch_size` together while one training step exceeds the budget
(every env's share of a batch and the minibatch count stay), then picks the most epochs, at most
the published `num_evals - 1`, whose rounding adds at most 5 % to the training steps the budget
needs (2e6 -> 13 steps = 2 129 920 env steps with 14 evals; 5e6 -> 32 steps in 16 epochs; the
table's own 20 evals would run 2e6 as 19 steps, 3.1e6 env steps). brax's SAC refuses a run whose
`min_replay_size` is its budget; `fit_sac` caps it at half the budget (a tiny check run).

Output: after each algo, the record `brax_peers_<algo>_<env>` (`bench.record`, kind brax_peers)
in the results folder (`--out`, default bench/results), replacing the file of that study and
device class. Its data:

    algo, env, brax             brax's version
    budget_env_steps, env_steps brax's own count at its last evaluation (>= the budget)
    wall_s          from before brax's `train` call to its parameters being ready: compile,
                    brax's evaluations included, imports and our evaluation not
    env_steps_per_s env_steps / wall_s
    curve           per brax evaluation: env_steps, wall_s, eval_reward (brax's mean episode
                    return, rewards unscaled), eval_length, eval_success (greedy flag rate,
                    where the env has `success`), brax_eval_s (brax's evaluations so far, s:
                    each runs all episode_length steps of its num_eval_envs, ended or not),
                    training_sps (brax's env steps/s of its last epoch, evaluations apart)
    first_eval_at_95            {env_steps, wall_s} of the first brax evaluation with eval_success
                    >= 0.95 (as our DDPG's in-run stop), else null
    eval            our greedy evaluation: episodes, seed, success_rate, mean_return,
                    mean_length, the env's final_* metrics, wall_s (compile included)
    flag_rate       eval.success_rate;  headline_met: flag_rate >= 0.95
    settings        {source, published, overrides, run}: brax's keywords as published, as set
                    on the command line, as passed (network settings under `network`)
"""

from __future__ import annotations

import argparse
import ast
import functools
import importlib.metadata
import inspect
import math
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
from brax.training.agents.ppo import networks as ppo_networks
from brax.training.agents.ppo import train as ppo_train
from brax.training.agents.sac import networks as sac_networks
from brax.training.agents.sac import train as sac_train

import envs_mjx
from bench import record
from bench.timing import device_kind, versions
from envs_mjx.brax_compat import jax_compat_for_brax_trainers, to_brax
from envs_mjx.core import AutoReset, Box
from jaxrl_robots.evaluate import make_evaluate

DEFAULT_BUDGETS = {"ppo": 2_000_000, "sac": 200_000}  # env steps
EVAL_SEED_OFFSET = 1000  # our evaluation's seed = --seed + this, as experiments/balancer_ddpg.toml
PPO_ROUNDING_SLACK = 1.05  # fit_ppo: brax's rounding of epochs may add at most 5 % of training steps
HEADLINE_FLAG_RATE = 0.95  # experiments/balancer_ddpg.toml: the flag in at least 95 of 100 greedy episodes

# The trainers by algo name; tests put stubs here.
TRAINERS: dict[str, Callable] = {"ppo": ppo_train.train, "sac": sac_train.train}
# Where a `network` setting goes: its keywords bind these factories (brax's defaults otherwise).
NETWORK_FACTORIES = {"ppo": ppo_networks.make_ppo_networks, "sac": sac_networks.make_sac_networks}

SOURCES = {
    "ppo": "brax notebooks/training.ipynb, train_fn['inverted_pendulum']",
    "sac": "mujoco_playground mujoco_playground/config/dm_control_suite_params.py, brax_sac_config (its default)",
}
# brax's keywords as published, less num_timesteps, episode_length and seed (ours: budget, max_steps, --seed).
PUBLISHED = {
    "ppo": {"num_evals": 20, "reward_scaling": 10.0, "normalize_observations": True, "action_repeat": 1,
            "unroll_length": 5, "num_minibatches": 32, "num_updates_per_batch": 4, "discounting": 0.97,
            "learning_rate": 3e-4, "entropy_cost": 1e-2, "num_envs": 2048, "batch_size": 1024},
    "sac": {"num_evals": 10, "reward_scaling": 1.0, "normalize_observations": True, "action_repeat": 1,
            "discounting": 0.99, "learning_rate": 1e-3, "num_envs": 128, "batch_size": 512,
            "grad_updates_per_step": 8, "max_replay_size": 1048576 * 4, "min_replay_size": 8192,
            "network": {"q_network_layer_norm": True}},
}
OURS = {"deterministic_eval": True, "num_eval_envs": 128}


def our_action(space: Box, brax_action: jax.Array) -> jax.Array:
    """brax's action in [-1, 1] as ours in [low, high], affinely, as `to_brax` maps it.

    brax_action: (..., d) float32. Returns (..., d) float32; the env clips as it does.
    """
    low = jnp.asarray(space.low, jnp.float32)
    high = jnp.asarray(space.high, jnp.float32)
    return low + (jnp.asarray(brax_action, jnp.float32) + 1.0) * 0.5 * (high - low)


def ppo_env_steps_per_training_step(settings: dict) -> int:
    return settings["batch_size"] * settings["num_minibatches"] * settings["unroll_length"] * settings["action_repeat"]


def fit_ppo(settings: dict, budget: int) -> dict:
    """PPO settings whose run brax does in about `budget` env steps (see the module docstring).

    While one training step exceeds the budget, num_envs and batch_size are halved together; then
    num_evals - 1 is the most epochs, at most the given num_evals - 1, whose rounding up adds at
    most 5 % to the training steps the budget needs (one epoch adds none). Raises ValueError where
    brax's divisibility assertion would fail.
    """
    fitted = dict(settings)
    if fitted["batch_size"] * fitted["num_minibatches"] % fitted["num_envs"]:
        raise ValueError(f"ppo: batch_size {fitted['batch_size']} * num_minibatches {fitted['num_minibatches']} "
                         f"must be a multiple of num_envs {fitted['num_envs']} (brax asserts it)")
    while (ppo_env_steps_per_training_step(fitted) > budget and fitted["batch_size"] % 2 == 0
           and fitted["num_envs"] % 2 == 0):
        fitted["batch_size"] //= 2
        fitted["num_envs"] //= 2
    needed = math.ceil(budget / ppo_env_steps_per_training_step(fitted))
    epochs = max(m for m in range(1, max(settings["num_evals"] - 1, 1) + 1)
                 if m * math.ceil(needed / m) <= PPO_ROUNDING_SLACK * needed)
    fitted["num_evals"] = epochs + 1
    return fitted


def ppo_planned_env_steps(settings: dict, budget: int) -> int:
    """The env steps brax's PPO runs for `budget` under `settings` (its epoch arithmetic)."""
    per_step = ppo_env_steps_per_training_step(settings)
    epochs = max(settings["num_evals"] - 1, 1)
    return epochs * math.ceil(budget / (epochs * per_step)) * per_step


def fit_sac(settings: dict, budget: int) -> dict:
    """SAC settings brax accepts for `budget` env steps: min_replay_size at most half of it."""
    if budget < 2 * settings["num_envs"]:
        raise ValueError(f"sac: budget {budget} env steps is below two actor steps of {settings['num_envs']} envs")
    return {**settings, "min_replay_size": min(settings["min_replay_size"], budget // 2)}


FITS = {"ppo": fit_ppo, "sac": fit_sac}


def trainer_kwargs(algo: str, run: dict) -> dict:
    """brax's keywords from the recorded settings: `network` becomes the algo's network_factory."""
    kwargs = {k: v for k, v in run.items() if k != "network"}
    if "network" in run:
        kwargs["network_factory"] = functools.partial(NETWORK_FACTORIES[algo], **run["network"])
    return kwargs


def curve_point(env_steps: int, wall_s: float, metrics: dict) -> dict:
    """One of brax's evaluations, from its progress_fn metrics (brax's keys `eval/...`)."""
    point = {"env_steps": int(env_steps), "wall_s": wall_s,
             "eval_reward": float(metrics.get("eval/episode_reward", math.nan)),
             "eval_length": float(metrics.get("eval/avg_episode_length", math.nan))}
    if "eval/episode_success" in metrics:
        point["eval_success"] = float(metrics["eval/episode_success"])
    for ours, theirs in (("brax_eval_s", "eval/walltime"), ("training_sps", "training/sps")):
        if theirs in metrics:
            point[ours] = float(metrics[theirs])
    return point


def first_at(curve: list[dict], rate: float) -> dict | None:
    """{env_steps, wall_s} of the first evaluation with eval_success >= rate, or None."""
    for point in curve:
        if point.get("eval_success", -1.0) >= rate:
            return {"env_steps": point["env_steps"], "wall_s": point["wall_s"]}
    return None


def greedy_eval(env, make_policy: Callable, params, episodes: int, seed: int) -> dict:
    """Our greedy evaluation of brax's policy: `episodes` envs of AutoReset(env), one episode each.

    make_policy: brax's `(params, deterministic) -> policy(obs (N, d_obs), key) -> (actions (N, d) in
    [-1, 1], extras)`. Returns EvalResult.as_dict() as floats, with episodes, seed and wall_s.
    """
    space = env.spec.action
    key_unused = jax.random.PRNGKey(0)  # brax's deterministic policy draws nothing

    def policy(policy_params, obs: jax.Array) -> jax.Array:
        actions, _ = make_policy(policy_params, deterministic=True)(obs, key_unused)
        return our_action(space, actions)

    evaluate = jax.jit(make_evaluate(AutoReset(env), policy, num_envs=episodes, episodes_per_env=1))
    start = time.perf_counter()
    result = jax.device_get(evaluate(params, jax.random.key(seed)))
    wall_s = time.perf_counter() - start
    return {"episodes": episodes, "seed": seed, **{k: float(v) for k, v in result.as_dict().items()},
            "wall_s": wall_s}


def run_peer(algo: str, env_name: str, budget: int, seed: int, overrides: dict, eval_episodes: int) -> dict:
    """Train brax's `algo` on our `env_name` for about `budget` env steps, then evaluate it our way.

    Returns the results entry (schema in the module docstring)."""
    env = envs_mjx.make(env_name)
    # An MJX env of ours builds its mjx.Model on first use and caches it. Built first inside brax
    # PPO's pmap'd reset, some of its scalars (opt.tolerance, ...) keep pmap's manual mesh in their
    # type and clash with the replicated params' mesh in every later jit ("Mesh for all inputs
    # should be equal"); tracing a reset here builds it outside any pmap. (Host numpy leaves in
    # the cached model would avoid it, but MJX's kinematics scan refuses numpy model fields.)
    jax.eval_shape(env.reset, jax.random.key(0))
    published = {**PUBLISHED[algo], **OURS}
    run = {**FITS[algo]({**published, **overrides}, budget), "num_timesteps": budget,
           "episode_length": env.spec.max_steps, "seed": seed}
    curve: list[dict] = []
    start = time.perf_counter()

    def progress(env_steps: int, metrics: dict) -> None:
        curve.append(curve_point(env_steps, time.perf_counter() - start, metrics))
        print(f"  {algo} {env_name}: {curve[-1]}", flush=True)

    with jax_compat_for_brax_trainers():
        make_policy, params, _ = TRAINERS[algo](to_brax(env), progress_fn=progress, **trainer_kwargs(algo, run))
    jax.block_until_ready(params)
    wall_s = time.perf_counter() - start
    env_steps = curve[-1]["env_steps"] if curve else budget
    evaluation = greedy_eval(env, make_policy, params, eval_episodes, seed + EVAL_SEED_OFFSET)
    return {
        "algo": algo, "env": env_name, "brax": importlib.metadata.version("brax"),
        "budget_env_steps": budget, "env_steps": env_steps, "wall_s": wall_s, "env_steps_per_s": env_steps / wall_s,
        "curve": curve, "first_eval_at_95": first_at(curve, HEADLINE_FLAG_RATE),
        "eval": evaluation, "flag_rate": evaluation["success_rate"],
        "headline_met": evaluation["success_rate"] >= HEADLINE_FLAG_RATE,
        "settings": {"source": SOURCES[algo], "published": PUBLISHED[algo], "overrides": overrides, "run": run},
    }


def parse_overrides(items: list[str], algos: tuple[str, ...]) -> dict[str, dict]:
    """`ALGO.NAME=VALUE` items as {algo: {name: value}}; VALUE a Python literal, else a string."""
    overrides: dict[str, dict] = {algo: {} for algo in algos}
    for item in items:
        target, sep, text = item.partition("=")
        algo, dot, name = target.partition(".")
        if not sep or not dot or algo not in algos:
            raise argparse.ArgumentTypeError(f"--set {item!r}: expected ALGO.NAME=VALUE with ALGO one of {algos}")
        if name != "network" and name not in inspect.signature(TRAINERS[algo]).parameters:
            raise argparse.ArgumentTypeError(f"--set {item!r}: {name!r} is not a keyword of brax's {algo}.train")
        try:
            overrides[algo][name] = ast.literal_eval(text)
        except (ValueError, SyntaxError):
            overrides[algo][name] = text
    return overrides


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m bench brax", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algos", default="sac,ppo", help="comma-separated, of: " + ", ".join(TRAINERS))
    parser.add_argument("--env", default="balancer", help="a name of envs_mjx.make (Box actions)")
    defaults = ", ".join(f"{algo} {steps:g}" for algo, steps in DEFAULT_BUDGETS.items())
    parser.add_argument("--budget-env-steps", type=int, default=None, help=f"env steps per algo; default {defaults}")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-episodes", type=int, default=100, help="episodes of our greedy evaluation")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="ALGO.NAME=VALUE")
    parser.add_argument("--out", default=None, help="results folder; default bench/results")
    args = parser.parse_args(argv)
    args.algos = tuple(a.strip() for a in args.algos.split(",") if a.strip())
    unknown = [a for a in args.algos if a not in TRAINERS]
    if unknown or not args.algos:
        parser.error(f"--algos {','.join(args.algos)}: known are {', '.join(TRAINERS)}")
    if args.env not in envs_mjx.names():
        parser.error(f"--env {args.env}: known are {', '.join(envs_mjx.names())}")
    if args.budget_env_steps is not None and args.budget_env_steps < 1:
        parser.error(f"--budget-env-steps {args.budget_env_steps}: must be at least 1")
    if args.eval_episodes < 1:
        parser.error(f"--eval-episodes {args.eval_episodes}: must be at least 1")
    try:
        args.overrides = parse_overrides(args.overrides, args.algos)
    except argparse.ArgumentTypeError as error:
        parser.error(str(error))
    return args


def main(argv: list[str] | None = None) -> dict[str, dict]:
    """Run the peers; returns {"<algo>_<env>": entry}."""
    args = parse_args(argv)
    results = {}
    for algo in args.algos:
        budget = args.budget_env_steps or DEFAULT_BUDGETS[algo]
        print(f"brax {algo} on {args.env}, {budget} env steps", flush=True)
        entry = run_peer(algo, args.env, budget, args.seed, args.overrides[algo], args.eval_episodes)
        name = f"{algo}_{args.env}"
        path = record.write(f"brax_peers_{name}", "brax_peers", entry, device=device_kind(),
                            command=record.command_line("bench.brax_peers", argv), folder=args.out,
                            versions=versions())
        results[name] = entry
        print(f"{name}: {entry['env_steps']} env steps in {entry['wall_s']:.1f} s "
              f"({entry['env_steps_per_s']:.3g} env steps/s), flag rate {entry['flag_rate']:.2f} "
              f"over {entry['eval']['episodes']} greedy episodes; wrote {path}", flush=True)
    return results


if __name__ == "__main__":
    main()
