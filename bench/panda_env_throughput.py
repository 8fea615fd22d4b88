"""Env-only throughput of the Panda reaching env: a compiled `lax.scan` of random-action steps.

    python -m bench.panda_env_throughput [--out DIR] [--sizes 1,64,1024,16384,262144] [--steps 200]

Each size N runs `steps` auto-reset steps of N envs as one compiled program; compile time is
reported apart from the best of 3 timed runs. Beside it, in the same run, two plain numpy
references on the host CPU: the kinematics step batched over N = 1024 poses (FK plus the reward
test, no target draws: less work than the env's step), and the whole env one at a time as a
gym-style env steps it (step, and at an episode's end the reset's 8 target candidates). Writes the
record `env_throughput_panda_reach` (`bench.record`, kind env_throughput) into DIR (default
bench/results).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from bench import record
from bench.timing import device_kind, time_env, versions
from envs_mjx.core import AutoReset
from envs_mjx.panda import FLANGE_D_M, PANDA_MDH, PandaReach


def numpy_fk(q: np.ndarray) -> np.ndarray:
    """The same modified-DH chain in numpy: q (N, 7) -> (N, 3)."""
    n = q.shape[0]
    pose = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
    for i, (a, d, alpha) in enumerate(PANDA_MDH):
        ct, st, ca, sa = np.cos(q[:, i]), np.sin(q[:, i]), np.cos(alpha), np.sin(alpha)
        t = np.zeros((n, 4, 4))
        t[:, 0, 0], t[:, 0, 1], t[:, 0, 3] = ct, -st, a
        t[:, 1, 0], t[:, 1, 1], t[:, 1, 2], t[:, 1, 3] = st * ca, ct * ca, -sa, -d * sa
        t[:, 2, 0], t[:, 2, 1], t[:, 2, 2], t[:, 2, 3] = st * sa, ct * sa, ca, d * ca
        t[:, 3, 3] = 1.0
        pose = pose @ t
    return pose[:, :3, 3] + FLANGE_D_M * pose[:, :3, 2]


def numpy_steps_per_s(num_envs: int, steps: int) -> float:
    rng = np.random.default_rng(0)
    q = rng.uniform(-2.0, 2.0, (num_envs, 7)).astype(np.float32)
    q[:, 6] = 0.0
    target = numpy_fk(q)
    start = time.perf_counter()
    for _ in range(steps):
        a = rng.integers(0, 12, num_envs)
        q[np.arange(num_envs), a // 2] += np.deg2rad(1.0) * (1 - 2 * (a % 2))
        reached = np.linalg.norm(numpy_fk(q) - target, axis=-1) < 0.02
        left = np.any(np.abs(q[:, :6]) > np.deg2rad(120.0), axis=-1)
        q[left] = 0.0
        del reached
    return num_envs * steps / (time.perf_counter() - start)


def numpy_single_env_steps_per_s(steps: int, seed: int = 0) -> float:
    """One env at a time, as a gym-style numpy env steps: the env's step (FK, reward, workspace
    test) and, when an episode ends, its reset (8 target candidates around the pose, the first
    at least 5 cm away), in a Python loop. Env steps/s on the host CPU."""
    rng = np.random.default_rng(seed)
    limit, span, omega = np.deg2rad(120.0), np.deg2rad(60.0), np.deg2rad(1.0)
    q = np.zeros(7)

    def draw_target(q: np.ndarray) -> np.ndarray:
        cand = np.zeros((8, 7))
        cand[:, :6] = np.clip(q[:6] + rng.uniform(0, 1, (8, 1)) * rng.uniform(-span, span, (8, 6)), -limit, limit)
        xyz = numpy_fk(cand)
        far = np.linalg.norm(xyz - numpy_fk(q[None])[0], axis=-1) >= 0.05
        return xyz[np.argmax(far) if far.any() else -1]

    target, t = draw_target(q), 0
    start = time.perf_counter()
    for _ in range(steps):
        a = rng.integers(0, 12)
        q[a // 2] += omega * (1 - 2 * (a % 2))
        t += 1
        left = np.any(np.abs(q[:6]) > limit)
        reached = np.linalg.norm(numpy_fk(q[None])[0] - target) <= 0.02 and not left
        if reached or left or t >= 200:
            if left:
                q[:6] = rng.uniform(-limit, limit, 6)
            target, t = draw_target(q), 0
    return steps / (time.perf_counter() - start)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default=None, help="results folder; default bench/results")
    parser.add_argument("--sizes", default="1,64,1024,16384,262144")
    parser.add_argument("--steps", type=int, default=200)
    args = parser.parse_args(argv)
    env = AutoReset(PandaReach())
    records = []
    for n in [int(s) for s in args.sizes.split(",")]:
        records.append(time_env(env, n, args.steps))
        print(f"N={n:>8}: {records[-1]['env_steps_per_s']:.3g} env steps/s "
              f"(compile {records[-1]['compile_s']:.1f} s)", flush=True)
    np_rate = numpy_steps_per_s(1024, 50)
    single_rate = numpy_single_env_steps_per_s(20_000)
    print(f"numpy N=1024 on the host CPU: {np_rate:.3g} env steps/s; one env at a time: {single_rate:.3g}",
          flush=True)
    data = {"env": "panda_reach", "substeps": None,
            "references": {"numpy_host_cpu": {"num_envs": 1024, "env_steps_per_s": np_rate},
                           "numpy_single_env_host_cpu": {"num_envs": 1, "env_steps_per_s": single_rate}},
            "records": sorted(records, key=lambda r: r["num_envs"])}
    path = record.write("env_throughput_panda_reach", "env_throughput", data, device=device_kind(),
                        command=record.command_line("bench.panda_env_throughput", argv), folder=args.out,
                        versions=versions())
    print(f"wrote {path}")
    return data


if __name__ == "__main__":
    main()
