"""Per-action latency of the numpy-only policy runtime on one CPU core (the Raspberry Pi path).

    python -m bench.export_latency [--policy FILE.npz] [--calls 20000] [--repeats 5] [--cpu 0] [--out FILE.json]

Without `--policy`, a child process builds a random-initialised Acrobot DQN with hidden widths
(512, 256) (optionally `--layer-norm`) and exports it to a temporary file, so this process imports
numpy and `jaxrl_robots.policy_runtime` only, as a robot would. BLAS and OpenMP are held to one
thread and the process is pinned to one core. Each repeat times `calls` single-observation
`Policy.act(obs)` calls one by one (perf_counter_ns around each, after a warm-up) on random
observations; the JSON line reports median / p90 / p99 microseconds over all repeats and the
minimum of each over the repeats (the machine may be shared: the minimum is the least disturbed).
"""

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "VECLIB_MAXIMUM_THREADS",
             "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"  # before numpy is imported: BLAS reads these once, at load

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from jaxrl_robots.policy_runtime import Policy  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
WARMUP_CALLS = 2000


def build_random_policy(path: Path, layer_norm: bool) -> None:
    """Export a random-initialised Acrobot DQN 6-512-256-3 to `path` (imports jax: run in a child)."""
    import jax

    import envs_mjx
    from jaxrl_robots import config, export
    from jaxrl_robots.agents import make_agent

    cfg = config.replace(config.load(), env={"name": "acrobot"}, agent={"hidden": (512, 256), "layer_norm": layer_norm})
    env = envs_mjx.make(cfg.env.name)
    agent, _ = make_agent(cfg, env.spec)
    export.export_policy(path, cfg, env, agent, agent.init(jax.random.key(0)).params)


def time_calls(policy: Policy, observations: list[np.ndarray]) -> np.ndarray:
    """(len(observations),) int64 nanoseconds of each `policy.act(obs)` call."""
    times = np.empty(len(observations), np.int64)
    clock = time.perf_counter_ns
    act = policy.act
    for i, obs in enumerate(observations):
        start = clock()
        act(obs)
        times[i] = clock() - start
    return times


def timer_overhead_ns(calls: int) -> float:
    """Median ns of an empty perf_counter_ns pair, the floor under every timed call."""
    clock = time.perf_counter_ns
    times = np.empty(calls, np.int64)
    for i in range(calls):
        start = clock()
        times[i] = clock() - start
    return float(np.median(times))


def percentiles_us(times_ns: np.ndarray) -> dict:
    p50, p90, p99 = np.percentile(times_ns, [50, 90, 99]) / 1e3
    return {"median_us": round(float(p50), 2), "p90_us": round(float(p90), 2), "p99_us": round(float(p99), 2)}


def blas_name() -> str | None:
    try:
        config = np.show_config(mode="dicts")
        return config["Build Dependencies"]["blas"]["name"]
    except Exception:  # numpy < 1.25 has no mode="dicts"; the BLAS name is a nicety
        return None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", help="exported policy .npz (default: a random Acrobot 6-512-256-3 DQN)")
    parser.add_argument("--layer-norm", action="store_true", help="the random policy has layer norm")
    parser.add_argument("--calls", type=int, default=20_000, help="timed calls per repeat (default 20000)")
    parser.add_argument("--repeats", type=int, default=5, help="repeats (default 5)")
    parser.add_argument("--cpu", type=int, default=0, help="core to pin to (default 0)")
    parser.add_argument("--out", help="also write the JSON to this file")
    parser.add_argument("--build", metavar="PATH", help=argparse.SUPPRESS)  # the child that exports
    args = parser.parse_args(argv)
    if args.build:
        build_random_policy(Path(args.build), args.layer_norm)
        return 0

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(args.policy) if args.policy else Path(tmp) / "acrobot_512_256.npz"
        if not args.policy:
            cmd = [sys.executable, "-m", "bench.export_latency", "--build", str(path)]
            pythonpath = os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])
            subprocess.run(cmd + (["--layer-norm"] if args.layer_norm else []), cwd=REPO, check=True,
                           env=dict(os.environ, PYTHONPATH=pythonpath))
        policy = Policy.load(path)

    os.sched_setaffinity(0, {args.cpu})
    rng = np.random.default_rng(0)
    observations = list(rng.standard_normal((args.calls, policy.obs_dim)).astype(np.float32))
    time_calls(policy, observations[:WARMUP_CALLS])
    repeats = [time_calls(policy, observations) for _ in range(args.repeats)]
    per_repeat = [percentiles_us(t) for t in repeats]
    network = policy.meta["network"]
    result = {
        "bench": "export_latency",
        "what": "Policy.act(obs), one (obs_dim,) float32 observation per call",
        "policy": args.policy or "random-initialised acrobot DQN",
        "sizes": network["sizes"],
        "layer_norm": network["layer_norm"],
        "head": network["head"]["type"],
        "calls_per_repeat": args.calls,
        "repeats": args.repeats,
        **percentiles_us(np.concatenate(repeats)),
        "min_of_repeats": {k: min(r[k] for r in per_repeat) for k in per_repeat[0]},
        "per_repeat": per_repeat,
        "timer_overhead_ns": timer_overhead_ns(args.calls),
        "cpu": args.cpu,
        "machine": platform.machine(),
        "processor": platform.processor() or None,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "blas": blas_name(),
    }
    line = json.dumps(result)
    print(line)
    if args.out:
        Path(args.out).write_text(line + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
