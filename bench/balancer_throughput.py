"""Env-only throughput of the MJX balancer against MuJoCo C on the same model, in one run.

    python -m bench.balancer_throughput [--out DIR] [--sizes 1,64,1024] [--steps 100]

MJX: `steps` auto-reset env steps (random accelerations in [-4, 4]; each env step is the env's
`substeps` = 4 physics steps) of N envs as one compiled `lax.scan`, reset included; compile time
apart from the best of 3 timed runs. MuJoCo C on the host CPU, the model of `load_model()` (the
same XML, timestep and solver): `mujoco.mj_step` in a Python loop on one thread (the servo
targets ramped per action as the env does), and `mujoco.rollout` of `--rollout-batch` open-loop
trajectories with random servo targets on all host cores. C rates are physics steps / 4, in env
steps, so every number counts the same physics. Writes the record `env_throughput_balancer`
(`bench.record`, kind env_throughput) into DIR (default bench/results).
"""

from __future__ import annotations

import argparse
import os
import time

import mujoco
import numpy as np

from bench import record
from bench.timing import device_kind, mjx_vs_c_data, mujoco_rollout_rate, time_env, versions
from envs_mjx.balancer import WHEEL_RADIUS_M, Balancer, load_model
from envs_mjx.core import AutoReset


def c_single_thread(model: mujoco.MjModel, actions: int, substeps: int, dt: float) -> float:
    """Env steps/s of mj_step on one thread, servo targets ramped by a random acceleration per action."""
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    accel = rng.uniform(-4.0, 4.0, actions)
    start = time.perf_counter()
    for a in accel:
        for _ in range(substeps):
            data.ctrl[:] = np.clip(data.ctrl + a / WHEEL_RADIUS_M * dt, -50.0, 50.0)
            mujoco.mj_step(model, data)
        if abs(data.qpos[2]) > 0.8:  # fell: restart, as the env does
            mujoco.mj_resetData(model, data)
    return actions / (time.perf_counter() - start)


def c_rollout(model: mujoco.MjModel, batch: int, actions: int, substeps: int, threads: int) -> float:
    """Env steps/s of mujoco.rollout: `batch` open-loop trajectories of random-walk servo targets."""
    nstep = actions * substeps
    rng = np.random.default_rng(1)
    ramp = rng.uniform(-4.0, 4.0, (batch, actions, 1, model.nu)) / WHEEL_RADIUS_M * model.opt.timestep
    control = np.clip(np.cumsum(np.repeat(ramp, substeps, axis=2).reshape(batch, nstep, model.nu), axis=1), -50, 50)
    return mujoco_rollout_rate(model, control, threads) / substeps


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default=None, help="results folder; default bench/results")
    parser.add_argument("--sizes", default="1,64,1024")
    parser.add_argument("--steps", type=int, default=100, help="env steps per MJX run")
    parser.add_argument("--c-actions", type=int, default=2000, help="env steps of the single-thread C loop")
    parser.add_argument("--rollout-batch", type=int, default=256)
    args = parser.parse_args(argv)
    env = AutoReset(Balancer())
    c = env.env.config
    model = load_model(c)
    records = []
    for n in [int(s) for s in args.sizes.split(",")]:
        rec = time_env(env, n, args.steps)
        records.append(rec)
        print(f"MJX N={n:>6}: {rec['env_steps_per_s']:.3g} env steps/s (compile {rec['compile_s']:.1f} s)", flush=True)
    single = c_single_thread(model, args.c_actions, c.substeps, c.timestep_s)
    threads = os.cpu_count() or 1
    multi = c_rollout(model, args.rollout_batch, args.steps, c.substeps, threads)
    print(f"MuJoCo C mj_step, 1 thread: {single:.3g} env steps/s; rollout, {threads} threads: {multi:.3g}", flush=True)
    data = mjx_vs_c_data("balancer", c, records, single, args.c_actions, multi, threads, args.rollout_batch, args.steps)
    path = record.write("env_throughput_balancer", "env_throughput", data, device=device_kind(),
                        command=record.command_line("bench.balancer_throughput", argv), folder=args.out,
                        versions=versions())
    print(f"wrote {path}")
    return data


if __name__ == "__main__":
    main()
