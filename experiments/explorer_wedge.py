"""Diagnose ExplorerBot's wedged minutes: where a greedy DQN policy bumps again and again, what it
does there, what its Q-values say and whether its observation window is aliased.

    python -m experiments.explorer_wedge RUN_DIR [--random 100 --seed 1000] [--protocol-rooms 40]
                                         [--pockets 500] [--min-collisions 3] [--out FILE.json]

Minutes (600 greedy steps at 10 Hz, scored with the paper's reward as the protocol does):
`--random N --seed S` are N resets of the run's env from `split(key(S), N)`, the episodes of
`jaxrl-robots eval` at that seed when N = eval.envs; `--protocol-rooms R` the protocol's start poses
x R rooms at key 1004 (its first 20 rooms are `experiments/explorer_protocol.py`'s); `--pockets N`
N resets with every start in an alcove (`pocket_prob` = 1, envs_mjx/explorer.py "Pocket rooms").

Per wedged minute (at least `--min-collisions` collisions; their share is "minutes_wedged") it
prints: the steps from its first to its last collision ("the wedge") and where the robot is then;
how often each action is taken in the wedge and outside it; the actions that start each collision
and the smallest front reading before them; the mean Q(s, a) of the greedy action in the wedge
against the discounted return the robot then really gets (the run's training reward, its
collision penalty included, at its gamma); the spread of the four Q-values; and two aliasing
checks: pairs of wedge steps with the same window (max difference < 0.02) whose true positions
differ by more than 1 cm, and the L2 distance from the windows before each collision to the
nearest window of the collision-free protocol minutes (with the distance from those minutes'
windows to the nearest window of another of them, for scale). Action letters: space 3's forward,
backward, left, right. `--out` writes every number as JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import envs_mjx
from envs_mjx.explorer import START_POSES
from experiments.explorer_protocol import SEED as PROTOCOL_SEED

STEPS = 600
ACTIONS = "FBLR"  # action space 3: forward, backward, turn left, turn right


def rollout(env, agent, params, poses, boxes):
    """Greedy minutes from given poses and rooms: per step (N, T, ...) obs, q, action, pose, collisions, reward."""

    def run(poses, boxes):
        state = jax.vmap(env.reset_at)(jax.random.split(jax.random.key(0), poses.shape[0]), poses, boxes)

        def body(s, _):
            q = agent.q_values(params, s.obs)
            a = jnp.argmax(q, axis=-1)
            s2 = jax.vmap(env.step)(s, a)
            return s2, {"obs": s.obs, "q": q, "a": a, "pose": s.info.pose, "coll": s2.info.collisions, "r": s2.reward}

        return jax.lax.scan(body, state, None, STEPS)[1]

    out = jax.device_get(jax.jit(run)(jnp.asarray(poses), jnp.asarray(boxes)))
    return {k: np.moveaxis(np.asarray(v), 0, 1) for k, v in out.items()}


def protocol_rooms(env, rooms):
    key_rooms, _ = jax.random.split(jax.random.key(PROTOCOL_SEED))
    keys = jax.vmap(lambda r: jax.random.fold_in(key_rooms, r))(jnp.arange(rooms))
    keys = jnp.tile(keys, (len(START_POSES),))
    poses = jnp.repeat(jnp.asarray(START_POSES, jnp.float32), rooms, axis=0)
    state = jax.jit(jax.vmap(env.reset_at))(keys, poses)
    names = [f"protocol start {s} room {r}" for s in range(len(START_POSES)) for r in range(rooms)]
    return np.asarray(state.info.pose), np.asarray(state.info.boxes), names


def resets(env, n, seed, label):
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(seed), n))
    return np.asarray(state.info.pose), np.asarray(state.info.boxes), [f"{label} seed {seed} #{i}" for i in range(n)]


def nearest(windows, bank):
    return np.array([np.sqrt(np.min(np.sum((bank - w) ** 2, axis=-1))) for w in windows])


def wedge_report(o, penalty, gamma, bank):
    coll = o["coll"]
    started = np.diff(np.concatenate([[0], coll]))
    hits = np.nonzero(started)[0]
    t0, t1 = int(hits[0]), int(hits[-1])
    wedge = np.zeros(STEPS, bool)
    wedge[t0:t1 + 1] = True
    ret = np.zeros(STEPS + 1)
    for t in range(STEPS - 1, -1, -1):
        ret[t] = o["r"][t] - penalty * started[t] + gamma * ret[t + 1]
    q_taken = o["q"][np.arange(STEPS), o["a"]]
    win, pos = o["obs"][wedge], o["pose"][wedge, 0:2]
    same = np.abs(win[:, None] - win[None]).max(-1) < 0.02
    apart = np.linalg.norm(pos[:, None] - pos[None], axis=-1) > 0.01
    np.fill_diagonal(same, False)
    freq = lambda m: {ACTIONS[a]: round(float(np.mean(o["a"][m] == a)), 3) for a in range(4)}  # noqa: E731
    return {
        "collisions": int(coll[-1]),
        "wedge_steps": [t0, t1],
        "wedge_position_m": np.round(pos.mean(0), 3).tolist(),
        "actions_in_wedge": freq(wedge),
        "actions_outside": freq(~wedge) if (~wedge).any() else None,
        "colliding_actions": {ACTIONS[a]: int(np.sum(o["a"][hits] == a)) for a in range(4)},
        "min_front_reading_before_collisions_median": float(np.median(o["obs"][hits, 2:6].min(-1))),
        "q_taken_in_wedge": float(q_taken[wedge].mean()),
        "realised_return_in_wedge": float(ret[:STEPS][wedge].mean()),
        "q_spread_in_wedge_median": float(np.median(np.ptp(o["q"][wedge], -1))),
        "same_window_pairs": int(same.sum() // 2),
        "same_window_pairs_positions_apart": int((same & apart).sum() // 2),
        "nearest_free_window_l2_median": float(np.median(nearest(o["obs"][hits], bank))),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.explorer_wedge", description=__doc__.split("\n")[0])
    parser.add_argument("run_dir")
    parser.add_argument("--random", type=int, default=100, help="minutes from the run env's resets (default 100)")
    parser.add_argument("--seed", type=int, default=1000, help="key of those resets (default 1000, eval's)")
    parser.add_argument("--protocol-rooms", type=int, default=40, help="rooms per protocol start pose (default 40)")
    parser.add_argument("--pockets", type=int, default=0, help="minutes started in an alcove (default 0)")
    parser.add_argument("--min-collisions", type=int, default=3)
    parser.add_argument("--out", help="write every number to this JSON file")
    args = parser.parse_args(argv)
    from jaxrl_robots import run

    cfg, trainer, agent_state = run.load_policy(args.run_dir)
    params = getattr(agent_state, trainer.agent.policy_field)
    penalty = float(dict(cfg.env_params).get("collision_penalty", 0.0))
    env = envs_mjx.make("explorer", **{**cfg.env_params, "collision_penalty": 0.0})
    sources = [protocol_rooms(env, args.protocol_rooms)]
    if args.random:
        sources.append(resets(env, args.random, args.seed, "random"))
    if args.pockets:
        sources.append(resets(envs_mjx.make("explorer", **{**cfg.env_params, "collision_penalty": 0.0,
                                                           "pocket_prob": 1.0}), args.pockets, args.seed, "pocket"))
    record = {"run": args.run_dir, "history": env.config.history, "collision_penalty": penalty,
              "sources": {}, "wedges": {}}
    bank = None
    for poses, boxes, names in sources:
        out = rollout(env, trainer.agent, params, poses, boxes)
        coll = out["coll"][:, -1]
        label = names[0].rsplit(" #", 1)[0] if "#" in names[0] else "protocol"
        record["sources"][label] = {"minutes": len(names), "collisions_per_min": float(coll.mean()),
                                    "minutes_with_collisions": float(np.mean(coll > 0)),
                                    "minutes_wedged": float(np.mean(coll >= args.min_collisions))}
        if bank is None:  # the protocol's collision-free minutes, every other step
            free = coll == 0
            bank = out["obs"][free][:, ::2].reshape(-1, out["obs"].shape[-1])
            trial = np.repeat(np.arange(int(free.sum())), STEPS // 2)
            pick = np.random.default_rng(0).choice(len(bank), 200, replace=False)
            own = [nearest(bank[i:i + 1], bank[trial != trial[i]])[0] for i in pick]
            record["free_window_nearest_l2_median"] = float(np.median(own))
        for i in np.nonzero(coll >= args.min_collisions)[0]:
            one = {k: v[i] for k, v in out.items()}
            record["wedges"][names[i]] = wedge_report(one, penalty, cfg.agent.gamma, bank)
    print(json.dumps(record, indent=1))
    if args.out:
        Path(args.out).write_text(json.dumps(record, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
