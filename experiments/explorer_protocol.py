"""The paper's evaluation of ExplorerBot (seeds/004, Figs. 4 and 6): the learned, random and hand-coded
policies, each run for one simulated minute from each of five fixed start locations; average reward
per step, plus collisions per minute.

    python -m experiments.explorer_protocol RUN_DIR [RUN_DIR ...] --out DIR [--rooms 20] [--seed 1004]

RUN_DIR: a run or results directory of an `explorer` experiment (several: seeds of one experiment,
reported one by one and averaged; the baselines run in the first one's env). The paper used one
room; a single obstacle draw can flatter or sink a policy, so each start location is run in
`--rooms` rooms (`Explorer.reset_at` draws the boxes from a fixed key per room, clear of that start
pose) and every policy meets the same rooms: 5 x rooms one-minute trials per policy. Start poses:
`envs_mjx.explorer.START_POSES`.

Every policy is scored on the paper's reward: a run trained with `collision_penalty` is evaluated
with it set to 0. Policies: "learned" (greedy in Q), "hand_coded" (the tuned controller mapped to the nearest action
of the run's action space, at the run's control rate), "random" (uniform over the run's actions, a
fresh key every step), and "hand_coded_50hz" (the controller setting motor speeds directly at
50 Hz, the paper's Fig. 6 baseline; same rooms and poses). Per policy: reward per step (mean over
trials of each trial's mean), its standard error over trials, collisions per minute, the fraction
of collision-free minutes, and two numbers behind the paper's reward hack (the random policy
backing into a wall, where the front sensors see nothing): the fraction of steps spent pressed
against something (`info.in_contact`) and the fraction pressed with all four readings at 1.

Writes DIR/protocol.json (every number, per trial too) and DIR/trajectories.png (one trajectory per
policy in the same room, obstacles drawn), and prints the table. Everything is pure JAX under one
`jit` per policy; `make_trials` is the reusable piece (tests use it on a small case).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import envs_mjx
from envs_mjx import explorer_policies
from envs_mjx.explorer import START_POSES, Explorer
from jaxrl_robots.config import ConfigError

ROOMS = 20  # rooms (obstacle draws) per start location
SEED = 1004  # key of the rooms and of the random policy's draws; none of training's
MINUTES = 1.0  # simulated minutes per trial (the paper's one-minute trials)

# policy(params, key, obs (N, 6 h)) -> actions; key is fresh each step (only the random policy uses it).
Policy = Callable[[Any, jax.Array, jax.Array], jax.Array]


@dataclasses.dataclass(frozen=True)
class Trials:
    """Per-trial results of one policy, leaves (S, R): S start poses x R rooms; positions (S, R, T + 1, 2)."""

    reward_per_step: np.ndarray  # mean reward over the trial's steps
    collisions: np.ndarray  # collisions in the trial
    contact_fraction: np.ndarray  # fraction of steps ending pressed against a wall or box
    blind_contact_fraction: np.ndarray  # ... pressed with every reading at 1 (nothing seen ahead)
    positions: np.ndarray  # x, y m after each step, the start first
    boxes: np.ndarray  # (S, R, K, 4) the rooms' obstacles, m


def make_trials(env: Explorer, policy: Policy, rooms: int, minutes: float = MINUTES) -> Callable:
    """`trials(params, key) -> Trials leaves as arrays`: the protocol for one policy in `env`.

    Trial (s, r) starts at START_POSES[s] in the room drawn by `reset_at` from the r-th room key
    (`fold_in(key_rooms, r)`, the same for every start pose, policy and action space: the room
    depends on the key, the pose and the obstacle settings only) and runs round(60 minutes
    control_hz) steps without a reset (`episode_s` is ignored: the env only flags truncation).
    """
    steps = int(round(60.0 * minutes * env.config.control_hz))
    poses = jnp.asarray(START_POSES, jnp.float32)
    num_poses = poses.shape[0]

    def trials(params: Any, key: jax.Array) -> dict:
        key_rooms, key_act = jax.random.split(key)
        room_keys = jax.vmap(lambda r: jax.random.fold_in(key_rooms, r))(jnp.arange(rooms))
        keys = jnp.broadcast_to(room_keys[None], (num_poses, rooms)).reshape(-1)  # (S R,), pose-major
        starts = jnp.repeat(poses, rooms, axis=0)
        state = jax.vmap(env.reset_at)(keys, starts)

        def body(state, key_step):
            state = jax.vmap(env.step)(state, policy(params, key_step, state.obs))
            blind = state.info.in_contact & jnp.all(state.obs[:, 2:6] >= 1.0, axis=-1)
            return state, (state.reward, state.info.in_contact, blind, state.info.pose[:, 0:2])

        final, (reward, contact, blind, position) = jax.lax.scan(body, state, jax.random.split(key_act, steps))
        positions = jnp.concatenate([state.info.pose[None, :, 0:2], position], axis=0)  # (T + 1, S R, 2)
        shape = (num_poses, rooms)
        return {
            "reward_per_step": jnp.mean(reward, axis=0).reshape(shape),
            "collisions": final.info.collisions.astype(jnp.float32).reshape(shape),
            "contact_fraction": jnp.mean(contact.astype(jnp.float32), axis=0).reshape(shape),
            "blind_contact_fraction": jnp.mean(blind.astype(jnp.float32), axis=0).reshape(shape),
            "positions": jnp.moveaxis(positions, 0, 1).reshape(shape + positions.shape[:1] + (2,)),
            "boxes": state.info.boxes.reshape(shape + state.info.boxes.shape[1:]),
        }

    return trials


def run_trials(env: Explorer, policy: Policy, params: Any, key: jax.Array, rooms: int,
               minutes: float = MINUTES) -> Trials:
    """Compile and run `make_trials` for one policy; numpy results."""
    out = jax.device_get(jax.jit(make_trials(env, policy, rooms, minutes))(params, key))
    return Trials(**{k: np.asarray(v) for k, v in out.items()})


def summarise(trials: Trials, minutes: float = MINUTES) -> dict:
    """Protocol numbers of one policy: means over all trials (and the reward's standard error)."""
    reward = trials.reward_per_step.ravel()
    return {
        "reward_per_step": float(np.mean(reward)),
        "reward_per_step_sem": float(np.std(reward, ddof=1) / np.sqrt(reward.size)) if reward.size > 1 else 0.0,
        "reward_per_step_by_start": np.mean(trials.reward_per_step, axis=1).tolist(),
        "collisions_per_min": float(np.mean(trials.collisions) / minutes),
        "collision_free_fraction": float(np.mean(trials.collisions == 0)),
        "contact_fraction": float(np.mean(trials.contact_fraction)),
        "blind_contact_fraction": float(np.mean(trials.blind_contact_fraction)),
        "trials": int(reward.size),
    }


# ---- the policies --------------------------------------------------------------------------------


def hand_coded(env: Explorer) -> tuple[Policy, Any]:
    policy = explorer_policies.make_hand_coded_policy(env.config)
    return (lambda gains, key, obs: policy(gains, obs)), explorer_policies.hand_coded_gains()


def random_policy(env: Explorer) -> tuple[Policy, Any]:
    policy = explorer_policies.make_random_policy(env.config)
    return (lambda params, key, obs: policy(key, obs)), ()


def fast_hand_coded_env(env: Explorer) -> Explorer:
    """The paper's Fig. 6 baseline: the same rooms, motor speeds set directly at 50 Hz."""
    return Explorer(dataclasses.replace(env.config, action_space=0, control_hz=50.0, history=1))


def learned(run_dir: str | Path) -> tuple[Explorer, Policy, Any]:
    """The env, greedy policy and agent state of a run or results directory of an `explorer` run."""
    from jaxrl_robots import run

    cfg, trainer, agent_state = run.load_policy(run_dir)
    if cfg.env.name != "explorer":
        raise ConfigError(f"{str(run_dir)!r}: env.name = {cfg.env.name!r}, the protocol is ExplorerBot's ('explorer')")
    env = envs_mjx.make(cfg.env.name, **{**cfg.env_params, "collision_penalty": 0.0})  # scored on the paper's reward
    return env, (lambda state, key, obs: trainer.agent.greedy(state, obs)), agent_state


# ---- report ----------------------------------------------------------------------------------------


def format_table(rows: dict) -> str:
    head = f"{'policy':<22} {'reward/step':>16} {'collisions/min':>15} {'free min':>9} {'contact':>8} {'blind':>7}"
    lines = [head, "-" * len(head)]
    for name, s in rows.items():
        lines.append(f"{name:<22} {s['reward_per_step']:>9.3f} +-{s['reward_per_step_sem']:.3f} "
                     f"{s['collisions_per_min']:>15.3f} {s['collision_free_fraction']:>9.2f} "
                     f"{s['contact_fraction']:>8.3f} {s['blind_contact_fraction']:>7.3f}")
    return "\n".join(lines)


def plot_trajectories(trials: dict, path: Path, start: int = 0, room: int = 0) -> None:
    """One trajectory per policy in room `room` from start pose `start`, obstacles drawn; one panel each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    names = list(trials)
    fig, axes = plt.subplots(1, len(names), figsize=(3.4 * len(names), 3.6), squeeze=False)
    for ax, name in zip(axes[0], names, strict=True):
        t = trials[name]
        half = 1.0  # drawn from the boxes' room below; the default room is 2 m
        for x0, y0, x1, y1 in t.boxes[start, room]:
            if x1 > x0 and y1 > y0:
                ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, color="0.35"))
        xy = t.positions[start, room]
        ax.plot(xy[:, 0], xy[:, 1], lw=0.8, color="tab:blue")
        ax.plot(*xy[0], "o", color="tab:green", ms=5, label="start")
        ax.plot(*xy[-1], "s", color="tab:red", ms=4, label="after 1 min")
        ax.add_patch(Rectangle((-half, -half), 2 * half, 2 * half, fill=False, lw=1.5, color="k"))
        ax.set_xlim(-half - 0.05, half + 0.05)
        ax.set_ylim(-half - 0.05, half + 0.05)
        ax.set_aspect("equal")
        ax.set_title(f"{name}\nreward/step {t.reward_per_step[start, room]:.2f}, "
                     f"{int(t.collisions[start, room])} collisions", fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0][0].legend(fontsize=7, loc="lower left")
    fig.suptitle(f"ExplorerBot, start pose {start}, room {room}: one simulated minute", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def evaluate_protocol(run_dirs: list[str], rooms: int = ROOMS, seed: int = SEED) -> tuple[dict, dict]:
    """Summaries (policy name -> numbers) and per-policy `Trials` of the protocol on the given runs."""
    key = jax.random.key(seed)
    trials = {}
    env = None
    for i, run_dir in enumerate(run_dirs):
        run_env, policy, params = learned(run_dir)
        if env is None:
            env = run_env
        elif run_env.config != env.config:
            raise ConfigError(f"{run_dir!r}: its env settings differ from {run_dirs[0]!r}'s")
        trials["learned" if len(run_dirs) == 1 else f"learned[{i}]"] = run_trials(env, policy, params, key, rooms)
    for name, (run_env, (policy, params)) in {
        "hand_coded": (env, hand_coded(env)),
        "hand_coded_50hz": (fast_hand_coded_env(env), hand_coded(fast_hand_coded_env(env))),
        "random": (env, random_policy(env)),
    }.items():
        trials[name] = run_trials(run_env, policy, params, key, rooms)
    rows = {name: summarise(t) for name, t in trials.items()}
    if len(run_dirs) > 1:
        seeds = [rows[f"learned[{i}]"] for i in range(len(run_dirs))]
        mean = {k: float(np.mean([s[k] for s in seeds])) for k in seeds[0] if k != "reward_per_step_by_start"}
        mean["reward_per_step_sem"] = float(np.std([s["reward_per_step"] for s in seeds], ddof=1) / np.sqrt(len(seeds)))
        mean["reward_per_step_by_start"] = np.mean([s["reward_per_step_by_start"] for s in seeds], axis=0).tolist()
        mean["trials"] = int(sum(s["trials"] for s in seeds))
        rows = {"learned (mean of runs)": mean, **rows}
    return rows, trials


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.explorer_protocol", description=__doc__.split("\n")[0])
    parser.add_argument("run_dirs", nargs="+", metavar="RUN_DIR")
    parser.add_argument("--out", required=True, help="directory for protocol.json and trajectories.png")
    parser.add_argument("--rooms", type=int, default=ROOMS, help=f"rooms per start location (default {ROOMS})")
    parser.add_argument("--seed", type=int, default=SEED, help=f"key of the rooms and random draws (default {SEED})")
    args = parser.parse_args(argv)
    try:
        if args.rooms < 1:
            raise ConfigError(f"--rooms = {args.rooms}: must be >= 1")
        rows, trials = evaluate_protocol(args.run_dirs, args.rooms, args.seed)
    except ConfigError as err:
        print(f"explorer_protocol: error: {err}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    table = format_table(rows)
    print(table)
    record = {
        "runs": [str(d) for d in args.run_dirs],
        "start_poses": [list(p) for p in START_POSES],
        "rooms_per_start": args.rooms,
        "minutes_per_trial": MINUTES,
        "seed": args.seed,
        "device": jax.devices()[0].device_kind,
        "policies": rows,
        "per_trial": {name: {"reward_per_step": t.reward_per_step.tolist(), "collisions": t.collisions.tolist()}
                      for name, t in trials.items()},
    }
    (out / "protocol.json").write_text(json.dumps(record, indent=2) + "\n")
    plot_trajectories(trials, out / "trajectories.png")
    print(f"wrote {out / 'protocol.json'} and {out / 'trajectories.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
