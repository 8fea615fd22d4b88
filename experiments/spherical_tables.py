"""The paper's tables for a trained spherical-robot run (seeds/002, Tables 1-3, Figs. 8 and 10).

    python -m experiments.spherical_tables RUN_DIR [RUN_DIR ...] --out DIR [--curves 100] [--seed 2002]
        [--no-readings]
    python -m experiments.spherical_tables --baseline --out DIR      # the hand-written follower only

Each policy (every RUN_DIR's greedy actor, and the hand-written `stanley_policy` baseline) follows,
for one lap or until it loses the curve (h_e >= 0.1 m) or t_max:
  * `--curves` fresh random curves of eqs. (4.6)-(4.8) drawn from `--seed` (not the training bank):
    Table 3's protocol (min / max / mean / std of Error over the fully traversed curves, and how
    many were), and the first 10 of them as Table 1 (Error, l_d, l, %path);
  * the classic curves of Table 2 (rectangle, circle, lemniscate).
Every episode starts at the curve's point 0, heading along it, so all policies meet the same starts.
With every Error: the episode's time (a completed lap's lap time, steps x 0.05 s) and the mean speed
over it (length travelled / time, m/s). Error is eq. (5.1) under our reading (the env's `error`: the
record ends at the lap or at h_e >= 0.1 m); unless --no-readings, each policy also drives every
curve for all of t_max without stopping, and Error under the other readings of
`trajectories.path_error_readings` is reported beside ours ("error_<reading>" in each row, their
mean and max over the fully traversed curves in Table 3).
Writes DIR/tables.json (every number), DIR/paths.png (desired vs travelled paths on the classic
curves, Figs. 8/10) and DIR/controls.png (the fork and wheel commands over time on them, Fig. 9),
and prints the tables. One `jit` per policy and curve set.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from envs_mjx import spherical, trajectories
from envs_mjx.spherical import Spherical

SEED = 2002  # key of the held-out curves; the training bank uses env.params.curve_seed (0)
CLASSIC = ("rectangle", "circle", "lemniscate")
PAPER_TABLE2 = {"rectangle": 0.004893, "circle": 0.003729, "lemniscate": 0.004866}


def laps(env: Spherical, act, params, curves: jax.Array, stop: bool = True):
    """Greedy laps of act(params, obs (N, D)) -> (N, 2) on curves (N, P, 2), from point 0 of each;
    pure (jit or vmap it over params). Returns the metrics at each episode's end, its steps (N,),
    the travelled positions (N, T + 1, 2) and the commands applied (N, T, 2: fork, wheel), the last
    two NaN after the end. stop=False drives every robot for all of t_max (T = max_steps actions)
    whatever happens, past a lap and past the loss of the curve: the record of
    `trajectories.path_error_readings`; its metrics and steps are then those of the last step."""
    n = curves.shape[0]
    state = jax.vmap(lambda c, k: env.start_on(c, k, 0))(curves, jax.random.split(jax.random.key(0), n))

    def body(state, _):
        action = act(params, state.obs)
        stepped = jax.vmap(env.step)(state, action)
        ended = (state.terminated | state.truncated) if stop else jnp.zeros_like(state.terminated)
        stepped = jax.tree.map(
            lambda new, old: jnp.where(jnp.reshape(ended, ended.shape + (1,) * (new.ndim - 1)), old, new),
            stepped, state)
        position = jnp.where(ended[:, None], jnp.nan, stepped.info.position)
        return stepped, (position, jnp.where(ended[:, None], jnp.nan, action))

    final, (positions, actions) = jax.lax.scan(body, state, None, length=env.config.max_steps)
    positions = jnp.concatenate([state.info.position[None], positions], 0)
    return final.metrics, final.info.steps, jnp.swapaxes(positions, 0, 1), jnp.swapaxes(actions, 0, 1)


def to_numpy(metrics, steps, positions, actions) -> dict:
    """`laps`' outputs as one dict of numpy arrays (metrics by name, steps, positions, actions)."""
    out = {k: np.asarray(v) for k, v in jax.device_get(metrics).items()}
    out.update(steps=np.asarray(steps), positions=np.asarray(positions), actions=np.asarray(actions))
    return out


def follow(env: Spherical, policy, curves: jax.Array, stop: bool = True) -> dict:
    """`laps` of policy(obs (N, D)) -> (N, 2) on curves (N, P, 2), as numpy (see `to_numpy`):
    per-curve metrics at the episode's end (error, path_pct, length_m, desired_length_m, success),
    steps, positions (N, T + 1, 2) and actions (N, T, 2)."""
    return to_numpy(*jax.device_get(jax.jit(lambda c: laps(env, lambda _, obs: policy(obs), None, c, stop))(curves)))


@jax.jit
def _readings(curves, positions, lap_end):
    valid = jnp.all(jnp.isfinite(positions), axis=-1)
    return jax.vmap(trajectories.path_error_readings)(curves, jnp.nan_to_num(positions), valid, lap_end)


def error_readings(curves: jax.Array, lapped: dict, whole: dict) -> dict:
    """Eq. (5.1) under each of `trajectories.ERROR_READINGS`, {name: (N,) numpy}, from the stopped
    laps (`follow`) and the same policy driven for all of t_max (`follow(..., stop=False)`) on the
    same curves: the unstopped run is the stopped one up to its end, then goes on."""
    out = _readings(curves, jnp.asarray(whole["positions"][:, 1:]), jnp.asarray(lapped["steps"]))
    return {k: np.asarray(v) for k, v in jax.device_get(out).items()}


def lap_speed(result: dict, control_dt_s: float) -> dict:
    """Per curve: the episode's time, s (steps x the control period), and the mean speed over it,
    m/s (the length travelled l over that time); for a completed lap, the lap time and lap speed."""
    time_s = result["steps"].astype(np.float64) * control_dt_s
    return {"time_s": time_s, "speed_m_s": result["length_m"] / np.maximum(time_s, 1e-9)}


@functools.partial(jax.jit, static_argnums=(0, 1))
def _greedy_laps(env: Spherical, agent, agent_state, curves: jax.Array):
    return laps(env, lambda state, obs: agent.greedy(state, obs), agent_state, curves)


def untraced(agent):
    """`agent` with the traced fields of its config sections (`config.traced_fields`: the
    hyper-parameters a sweep varies inside one program, such as agent.obs_features) at their
    defaults. An agent reads those from its HParams, never from its static settings, and its greedy
    policy reads no HParams: the greedy laps of agents that differ only in them are one program."""
    changes = {}
    for f in dataclasses.fields(agent):
        section = getattr(agent, f.name)
        if dataclasses.is_dataclass(section) and not isinstance(section, type):
            traced = {g.name: g.default for g in dataclasses.fields(section) if g.metadata.get("traced")}
            if traced:
                changes[f.name] = dataclasses.replace(section, **traced)
    return dataclasses.replace(agent, **changes)


def follow_greedy(env: Spherical, agent, agent_state, curves: jax.Array) -> dict:
    """`follow` for an agent's greedy policy, its state an argument of the compiled program: runs of
    the same env and agent settings (the members of a sweep, whatever traced fields they vary, see
    `untraced`) share one compile."""
    return to_numpy(*jax.device_get(_greedy_laps(env, untraced(agent), agent_state, curves)))


def eval_env(trainer) -> Spherical:
    """The env of a trained run, on random curves drawn by the caller (no training bank)."""
    base = trainer.env.env if hasattr(trainer.env, "env") else trainer.env  # inside AutoReset
    return Spherical(dataclasses.replace(base.config, curve="random", curve_bank=0, polygon_share=0.0))


def table3(result: dict) -> dict:
    """Table 3's row: Error statistics over the fully traversed curves, and their number; where the
    result has them (`lap_speed`, `error_readings` as "error_<name>"), the mean lap time and lap
    speed over the same curves (min and max of the speed) and the mean Error under each reading."""
    full = result["path_pct"] >= 100.0
    errors = result["error"][full]
    stats = {"min": float(errors.min()), "max": float(errors.max()), "mean": float(errors.mean()),
             "std": float(errors.std())} if full.any() else {}
    if full.any() and "speed_m_s" in result:
        speed = result["speed_m_s"][full]
        stats.update(lap_time_s=float(result["time_s"][full].mean()), lap_speed_m_s=float(speed.mean()),
                     lap_speed_min_m_s=float(speed.min()), lap_speed_max_m_s=float(speed.max()))
    readings = {k[len("error_"):]: v for k, v in result.items() if k.startswith("error_")}
    if full.any() and readings:
        stats["readings"] = {name: {"mean": float(v[full].mean()), "max": float(v[full].max())}
                             for name, v in readings.items()}
    return {**stats, "fully_traversed": int(full.sum()), "curves": int(full.size)}


def rows(result: dict, names) -> list[dict]:
    extra = [k for k in ("time_s", "speed_m_s") if k in result]
    extra += [k for k in result if k.startswith("error_")]
    return [{"curve": str(name), "error": float(result["error"][i]), "l_d": float(result["desired_length_m"][i]),
             "l": float(result["length_m"][i]), "path_pct": float(result["path_pct"][i]),
             **{k: float(result[k][i]) for k in extra}}
            for i, name in enumerate(names)]


def scored(env: Spherical, policy, curves: jax.Array, readings: bool) -> dict:
    """`follow` on curves with each curve's time and speed (`lap_speed`) and, with `readings`, its
    Error under every reading (`error_readings`, as "error_<name>"; one more t_max run per curve)."""
    result = follow(env, policy, curves)
    result.update(lap_speed(result, env.config.timestep_s * env.config.substeps))
    if readings:
        whole = follow(env, policy, curves, stop=False)
        result.update({f"error_{k}": v for k, v in error_readings(curves, result, whole).items()})
    return result


def policies(run_dirs: list[str], baseline: bool) -> tuple[dict, spherical.SphericalConfig]:
    """name -> (env, policy fn); the env of the first run (or the default one for the baseline)."""
    from jaxrl_robots.run import load_policy  # jaxrl_robots only when a run is evaluated

    out, config = {}, None
    for run_dir in run_dirs:
        cfg, trainer, agent_state = load_policy(run_dir)
        if cfg.env.name != "spherical":
            raise SystemExit(f"{run_dir}: env {cfg.env.name!r}, not a spherical run")
        env = eval_env(trainer)
        config = config or env.config
        out[str(run_dir)] = (env, lambda obs, t=trainer, s=agent_state: t.agent.greedy(s, obs))
    config = config or spherical.SphericalConfig()
    if baseline or not run_dirs:
        out["stanley"] = (Spherical(config), jax.vmap(spherical.stanley_policy))
    return out, config


def plot(results: dict, curves: np.ndarray, names: list[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = list(range(min(6, len(names))))
    fig, axes = plt.subplots(1, len(shown), figsize=(3.2 * len(shown), 3.4), squeeze=False)
    for ax, i in zip(axes[0], shown, strict=True):
        closed = np.concatenate([curves[i], curves[i][:1]])
        ax.plot(closed[:, 0], closed[:, 1], "k-", lw=1.5, label="desired")
        for name, result in results.items():
            ax.plot(result["positions"][i, :, 0], result["positions"][i, :, 1], "--", lw=1, label=Path(name).name)
        ax.set_title(names[i], fontsize=9)
        ax.set_aspect("equal")
        ax.tick_params(labelsize=7)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_controls(results: dict, names: list[str], control_dt_s: float, path: Path) -> None:
    """Fig. 9: the fork command (tanh head, [-1, 1]) and the wheel command (sigmoid head, [0, 1])
    over time, one column per curve, one line per policy, until each episode's end."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(names), figsize=(3.6 * len(names), 4.4), squeeze=False, sharex="col")
    for col, curve in enumerate(names):
        for name, result in results.items():
            actions = result["actions"][col]
            t = np.arange(actions.shape[0]) * control_dt_s
            for row in range(2):
                axes[row][col].plot(t, actions[:, row], lw=0.8, label=Path(name).name)
        axes[0][col].set_title(curve, fontsize=9)
        axes[1][col].set_xlabel("time, s", fontsize=8)
    axes[0][0].set_ylabel("fork command", fontsize=8)
    axes[1][0].set_ylabel("wheel command", fontsize=8)
    for ax in axes.flat:
        ax.tick_params(labelsize=7)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dirs", nargs="*")
    parser.add_argument("--out", required=True)
    parser.add_argument("--curves", type=int, default=100)
    parser.add_argument("--seed", type=int, default=SEED)
    parser.add_argument("--baseline", action="store_true", help="also run the hand-written follower")
    parser.add_argument("--no-readings", dest="readings", action="store_false",
                        help="only our reading of Error (no second, unstopped t_max run per curve)")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    named, config = policies(args.run_dirs, args.baseline)
    keys = jax.random.split(jax.random.key(args.seed), args.curves)
    random = spherical.random_curves(keys, config.curve_points)
    classic = jnp.stack([trajectories.classic_curves(config.curve_points)[name] for name in CLASSIC])
    report, shown = {"seed": args.seed, "policies": {}}, {}
    for name, (env, policy) in named.items():
        held_out = scored(env, policy, random, args.readings)
        classic_result = scored(env, policy, classic, args.readings)
        report["policies"][name] = {
            "table1": rows({k: v[:10] for k, v in held_out.items()}, range(1, min(10, args.curves) + 1)),
            "table2": rows(classic_result, CLASSIC),
            "table3": table3(held_out),
        }
        shown[name] = classic_result
        t3 = report["policies"][name]["table3"]
        print(f"\n== {name}")
        print("Table 1 (10 held-out random curves): No  Error  l_d  l  %path  time s  speed m/s")
        for row in report["policies"][name]["table1"]:
            print(f"  {row['curve']:>3}  {row['error']:.6f}  {row['l_d']:.3f}  {row['l']:.3f}  {row['path_pct']:.1f}"
                  f"  {row['time_s']:.1f}  {row['speed_m_s']:.3f}")
        print("Table 2: curve  Error (paper)  l_d  l  %path  time s  speed m/s")
        for row in report["policies"][name]["table2"]:
            print(f"  {row['curve']:<10}  {row['error']:.6f} ({PAPER_TABLE2[row['curve']]})  {row['l_d']:.3f}  "
                  f"{row['l']:.3f}  {row['path_pct']:.1f}  {row['time_s']:.1f}  {row['speed_m_s']:.3f}")
        print(f"Table 3 ({t3['curves']} held-out curves, n = {config.num_points}): fully traversed "
              f"{t3['fully_traversed']}; Error over those: " +
              (f"min {t3['min']:.6f} max {t3['max']:.6f} mean {t3['mean']:.6f} std {t3['std']:.6f}; "
               f"lap {t3['lap_time_s']:.1f} s at {t3['lap_speed_m_s']:.3f} m/s mean"
               if t3["fully_traversed"] else "none"))
        for reading, stats in t3.get("readings", {}).items():
            print(f"  Error read as {reading}: mean {stats['mean']:.6f} max {stats['max']:.6f}")
    (out / "tables.json").write_text(json.dumps(report, indent=2))
    plot(shown, np.asarray(classic), list(CLASSIC), out / "paths.png")
    plot_controls(shown, list(CLASSIC), config.timestep_s * config.substeps, out / "controls.png")
    return report


if __name__ == "__main__":
    main()
