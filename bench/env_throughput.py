"""Env-only throughput of every registered env, with its references measured in the same run.

    python -m bench env [--envs panda,balancer,spherical,explorer,cartpole,acrobot] [--sizes 1,4,16]
                        [--steps 100] [--out DIR | FILE.json]

Ours: for each env (a name of `envs_mjx.make`; "panda" is short for "panda_reach"; default all of
them) and each size N, `steps` auto-reset env steps of N vmapped envs under uniform random actions
(`bench.timing.make_env_rollout`: Box by `uniform`, Discrete by `randint`) as one compiled
`lax.scan`, reset included; compile seconds apart from the best of 3 timed runs. Default sizes:
powers of 4 from 1 to 65536 on an accelerator, to 1024 on CPU. A size that fails (out of memory,
say) is recorded with its error and the run goes on.

References, in the same run:
  * MJX envs (balancer, balancer_discrete, spherical): MuJoCo C on the host CPU on the same model,
    `mj_step` in a Python loop on one thread and `mujoco.rollout` of 256 open-loop trajectories of
    `steps` env steps on all cores (bench/balancer_throughput.py, bench/spherical_throughput.py;
    C rates are physics steps / substeps, so they count env steps of the same physics;
    balancer_discrete shares the balancer's: the same model and physics, continuous commands);
  * panda_reach: bench/panda_env_throughput.py's numpy kinematics step batched over N = 1024 (50
    steps), and its numpy env stepped one at a time, gym-style (20 000 steps);
  * cartpole, acrobot, pendulum: gymnax's CartPole-v1, Acrobot-v1, Pendulum-v1 in the same
    vmapped scan at the same N and steps, if gymnax imports (it is not a dependency; it lives in
    bench/.venv-peers and travels to the GPU machine as a wheel), else "not installed".
explorer has no reference.

Output: one record per env (`bench.record`, kind env_throughput), study `env_throughput_<env>`, in
the results folder (`--out`, default bench/results), replacing the file of that study and device
class; written after every size, so a run cut at a time limit keeps the sizes it finished. Its data:

    env, settings, substeps     the registry name, the config overrides of the bench, physics steps
                 per env step (null where the env has no sub-step loop)
    references   the references timed once in the run (MuJoCo C, numpy), as in a record
    records      one per size, sorted by N:
        num_envs, steps
        compile_s           first call, compile included, s
        best_s              best of 3 later calls, s
        env_steps_per_s     num_envs * steps / best_s
        physics_steps_per_s env_steps_per_s * substeps (only with substeps)
        references          {name: {env_steps_per_s, its settings, ratio = ours / it}, or "not installed",
                             or {error}}; gymnax's is timed at this record's N and steps
        error               instead of compile_s .. physics_steps_per_s where this size failed
"""

from __future__ import annotations

import argparse
import importlib.metadata
import os
from collections.abc import Callable

import jax
import jax.numpy as jnp

import envs_mjx
from bench import balancer_throughput, record, spherical_throughput
from bench.panda_env_throughput import numpy_single_env_steps_per_s, numpy_steps_per_s
from bench.timing import compile_and_best, device_kind, make_random_actions, time_env, versions
from envs_mjx.balancer import load_model as load_balancer_model
from envs_mjx.core import ActionSpace, AutoReset
from envs_mjx.spherical import load_model as load_spherical_model

ALIASES = {"panda": "panda_reach"}
# Settings the bench runs an env with, as the per-env scripts and the training configs do:
# spherical draws each reset's curve from a bank made once (a fresh curve per reset is slow).
BENCH_SETTINGS = {"spherical": {"curve_bank": 1024}}
GYMNAX_IDS = {"cartpole": "CartPole-v1", "acrobot": "Acrobot-v1", "pendulum": "Pendulum-v1"}
ROLLOUT_BATCH = 256  # trajectories of the mujoco.rollout reference, as the per-env scripts
NUMPY_NUM_ENVS, NUMPY_STEPS = 1024, 50  # the batched numpy Panda reference, as bench/panda_env_throughput.py
NUMPY_SINGLE_STEPS = 20_000  # the one-env-at-a-time numpy Panda reference
ERROR_CHARS = 500  # an error message is cut to this many characters (XLA's OOM report is long)


def default_sizes(backend: str) -> tuple[int, ...]:
    """Powers of 4 from 1: up to 1024 on "cpu", up to 65536 on any other backend."""
    top = 1024 if backend == "cpu" else 65536
    return tuple(4**i for i in range(20) if 4**i <= top)


def describe_error(error: Exception) -> str:
    return f"{type(error).__name__}: {error}"[:ERROR_CHARS]


def guarded(measure: Callable[[], dict]) -> dict:
    """measure(), or {"error": ...} if it raised: one failing reference does not stop the run."""
    try:
        return measure()
    except Exception as error:  # recorded; the run goes on
        return {"error": describe_error(error)}


def mujoco_c_references(single: Callable[[], float], rollout: Callable[[int], float], steps: int,
                        c_actions: int) -> dict:
    threads = os.cpu_count() or 1
    return {
        "mujoco_c_1_thread": guarded(lambda: {"env_steps_per_s": single(), "actions": c_actions}),
        "mujoco_rollout": guarded(lambda: {"env_steps_per_s": rollout(threads), "threads": threads,
                                           "batch": ROLLOUT_BATCH, "actions": steps}),
    }


def balancer_references(config, steps: int) -> dict:
    """MuJoCo C on the balancer's model: bench/balancer_throughput.py's loop (2000 actions) and rollout."""
    model = load_balancer_model(config)
    c_actions = 2000
    return mujoco_c_references(
        lambda: balancer_throughput.c_single_thread(model, c_actions, config.substeps, config.timestep_s),
        lambda threads: balancer_throughput.c_rollout(model, ROLLOUT_BATCH, steps, config.substeps, threads),
        steps, c_actions)


def spherical_references(config, steps: int) -> dict:
    """MuJoCo C on the spherical robot's model: bench/spherical_throughput.py's loop (1000 actions) and rollout."""
    model = load_spherical_model(config)
    c_actions = 1000
    return mujoco_c_references(
        lambda: spherical_throughput.c_single_thread(model, c_actions, config.substeps),
        lambda threads: spherical_throughput.c_rollout(model, ROLLOUT_BATCH, steps, config.substeps, threads),
        steps, c_actions)


def numpy_reference(config, steps: int) -> dict:
    """The numpy Panda references of bench/panda_env_throughput.py on the host CPU (their default
    settings): the kinematics step batched over 1024 poses, and the whole env one at a time."""
    del config, steps  # the numpy steps hard-code the default task, at their own N and steps
    return {"numpy_host_cpu": guarded(lambda: {"env_steps_per_s": numpy_steps_per_s(NUMPY_NUM_ENVS, NUMPY_STEPS),
                                               "num_envs": NUMPY_NUM_ENVS, "steps": NUMPY_STEPS}),
            "numpy_single_env_host_cpu": guarded(lambda: {
                "env_steps_per_s": numpy_single_env_steps_per_s(NUMPY_SINGLE_STEPS), "num_envs": 1,
                "steps": NUMPY_SINGLE_STEPS})}


# Env name -> references measured once per run: (env config, steps) -> {name: measurement}.
REFERENCES = {
    "balancer": balancer_references,
    "balancer_discrete": balancer_references,
    "spherical": spherical_references,
    "panda_reach": numpy_reference,
}


def make_gymnax_rollout(env, params, space: ActionSpace, num_envs: int, steps: int):
    """jit: key -> episodes ended; gymnax's env in the scan of `make_env_rollout`: reset of
    `num_envs` envs, then `steps` steps of random actions of our env's `space` (gymnax's
    `step` resets ended episodes itself)."""
    random_actions = make_random_actions(space)

    def run(key):
        key_reset, key_steps = jax.random.split(key)
        _, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(key_reset, num_envs), params)

        def body(carry, key_t):
            key_act, key_step = jax.random.split(key_t)
            _, carry, _, done, _ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                jax.random.split(key_step, num_envs), carry, random_actions(key_act, num_envs), params)
            return carry, jnp.sum(done)

        _, done = jax.lax.scan(body, state, jax.random.split(key_steps, steps))
        return jnp.sum(done)

    return jax.jit(run)


def gymnax_reference(gymnax_id: str, space: ActionSpace, num_envs: int, steps: int) -> dict | str:
    """gymnax's `gymnax_id` in the same scan at the same size, or "not installed"."""
    try:
        import gymnax  # not a dependency of the project: only where the peers' wheel is installed
    except ImportError:
        return "not installed"

    def measure() -> dict:
        env, params = gymnax.make(gymnax_id)
        compile_s, best_s = compile_and_best(make_gymnax_rollout(env, params, space, num_envs, steps))
        return {"env": gymnax_id, "version": importlib.metadata.version("gymnax"), "num_envs": num_envs,
                "steps": steps, "compile_s": compile_s, "best_s": best_s,
                "env_steps_per_s": num_envs * steps / best_s}

    return guarded(measure)


def with_ratios(references: dict, env_steps_per_s: float | None) -> dict:
    """Each measured reference with `ratio` = ours / its env steps/s (none where ours failed)."""
    return {name: {**ref, "ratio": env_steps_per_s / ref["env_steps_per_s"]}
            if env_steps_per_s is not None and isinstance(ref, dict) and "env_steps_per_s" in ref else ref
            for name, ref in references.items()}


def measure_env(name: str, sizes: tuple[int, ...], steps: int, save: Callable[[dict], None]) -> dict:
    """The entry of env `name`: its records at each size, references included; `save(entry so far)`
    after each size."""
    env = AutoReset(envs_mjx.make(name, **BENCH_SETTINGS.get(name, {})))
    config = env.env.config
    substeps = getattr(config, "substeps", None)
    once = REFERENCES[name](config, steps) if name in REFERENCES else {}
    entry = {"env": name, "settings": BENCH_SETTINGS.get(name, {}), "substeps": substeps, "references": once,
             "records": []}
    for n in sizes:
        size = {"num_envs": n, "steps": steps}
        try:
            size.update(time_env(env, n, steps))
            if substeps is not None:
                size["physics_steps_per_s"] = size["env_steps_per_s"] * substeps
        except Exception as error:  # out of memory at one size, say: recorded, the run goes on
            size["error"] = describe_error(error)
        references = dict(once)
        if name in GYMNAX_IDS:
            references["gymnax"] = gymnax_reference(GYMNAX_IDS[name], env.spec.action, n, steps)
        size["references"] = with_ratios(references, size.get("env_steps_per_s"))
        entry["records"] = sorted([*entry["records"], size], key=lambda r: r["num_envs"])
        save(entry)
        print(summary_line(name, size), flush=True)
    return entry


def summary_line(name: str, size: dict) -> str:
    head = f"{name:>17} N={size['num_envs']:>6}: "
    if "error" in size:
        return head + size["error"].splitlines()[0][:200]
    refs = ", ".join(f"{k} x{v['ratio']:.3g}" for k, v in size["references"].items()
                     if isinstance(v, dict) and "ratio" in v)
    return (head + f"{size['env_steps_per_s']:.3g} env steps/s (compile {size['compile_s']:.1f} s)"
            + (f"; ours / {refs}" if refs else ""))


def env_names(text: str | None) -> tuple[str, ...]:
    """Comma-separated names (aliases resolved), or every registered env."""
    if text is None:
        return envs_mjx.names()
    names = tuple(ALIASES.get(s.strip(), s.strip()) for s in text.split(",") if s.strip())
    unknown = [n for n in names if n not in envs_mjx.names()]
    if unknown:
        raise argparse.ArgumentTypeError(f"unknown env {', '.join(unknown)}; known: {', '.join(envs_mjx.names())}, "
                                         f"and {', '.join(f'{a} = {n}' for a, n in ALIASES.items())}")
    return names


def positive_ints(text: str) -> tuple[int, ...]:
    sizes = tuple(int(s) for s in text.split(",") if s.strip())
    if not sizes or min(sizes) < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: comma-separated positive integers")
    return sizes


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m bench env", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", type=env_names, default=None, help="comma-separated; default every registered env")
    parser.add_argument("--sizes", type=positive_ints, default=None,
                        help="numbers of envs N; default powers of 4 to 65536 (GPU) or 1024 (CPU)")
    parser.add_argument("--steps", type=int, default=100, help="env steps per timed run")
    parser.add_argument("--out", default=None, help="results folder; default bench/results")
    args = parser.parse_args(argv)
    if args.steps < 1:
        parser.error(f"--steps {args.steps}: must be at least 1")
    return args


def main(argv: list[str] | None = None) -> dict[str, dict]:
    """Run the bench; returns {env name: this run's entry}."""
    args = parse_args(argv)
    names = args.envs if args.envs is not None else env_names(None)
    sizes = args.sizes if args.sizes is not None else default_sizes(jax.default_backend())
    folder = args.out if args.out is not None else record.RESULTS_DIR
    command = record.command_line("bench.env_throughput", argv)
    print(f"env throughput of {', '.join(names)} at N = {', '.join(map(str, sizes))}, {args.steps} steps -> {folder}",
          flush=True)
    results, device, run_versions = {}, device_kind(), versions()
    for name in names:
        def save(entry: dict, name: str = name) -> None:
            record.write(f"env_throughput_{name}", "env_throughput", entry, device=device, command=command,
                         folder=folder, versions=run_versions)

        results[name] = measure_env(name, sizes, args.steps, save)
        print(f"wrote {folder}/{record.file_name(f'env_throughput_{name}', record.device_class(device))}", flush=True)
    return results

if __name__ == "__main__":
    main()
