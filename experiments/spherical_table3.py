"""The appendix experiment of seeds/002 (Table 3) as one command: one DDPG run per number n of
nearest curve points in the observation, each scored on the same held-out random curves.

    python -m experiments.spherical_table3 --out DIR [--points 1,2,...,13] [--curves 100]
        [--seed 2002] [--one-program] [--config experiments/spherical_ddpg.toml]
        [--set section.field=value ...]

For each n, DIR/n_<n>/ is a run directory of the config with env.params.num_points = n and the
--set overrides: trained (`jaxrl-robots train`'s runner, so its in-run stop applies), resumed from
its checkpoint if an earlier command was interrupted, skipped if it has finished (summary.json).

With --one-program, every n is instead a member of one sweep (`jaxrl-robots sweep`, one compiled
program, the way to use a GPU), in DIR/sweep/: the env observes max(n) points and member n's
networks read its first 36 + 2n features (`agent.obs_features`; the weights on the rest are 0 and
stay 0, the others are drawn as for a 36 + 2n input), which is the run of n points in another
layout. A sweep has no in-run stop, so `train.keep_best` is set (each member keeps its best chunk
by the in-run check); nothing resumes inside the program; a finished sweep is kept.

Each policy then follows `--curves` fresh random curves of key `--seed` (the same curves for
every n, not the training bank), from point 0 for one lap, as `experiments.spherical_tables` does;
table3.json in its run directory holds its row (min, max, mean and std of Error over the fully
traversed curves, and how many were) and DIR/table3.json all rows, printed beside the paper's.
Rerunning the command after an interruption redoes only what is missing.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import jax

from envs_mjx import spherical
from envs_mjx.spherical import SphericalConfig, obs_features
from experiments import spherical_tables
from jaxrl_robots import config, run, sweep

DEFAULT_CONFIG = Path(__file__).parent / "spherical_ddpg.toml"
POINTS = tuple(range(1, 14))  # the paper trained n = 1 ... 13
ROW_FILE = "table3.json"
SWEEP_DIR = "sweep"
# Table 3 of the paper: n -> (min, max, mean, std of Error, fully traversed of 100), as printed. Its
# text says n = 1, 2, 6 and 12 traversed no curve fully, yet it prints a row for 12 and none for 13.
PAPER = {3: (0.000085, 0.031778, 0.003632, 0.006708, 88), 4: (0.000210, 0.773589, 0.043003, 0.163012, 75),
         5: (0.000129, 0.784409, 0.021916, 0.114405, 87), 7: (0.000146, 0.031125, 0.002794, 0.005102, 100),
         8: (0.000237, 0.964662, 0.022405, 0.121418, 83), 9: (0.000147, 0.057071, 0.004528, 0.008816, 89),
         10: (0.000226, 0.773679, 0.012520, 0.080740, 100), 11: (0.000106, 0.877702, 0.014017, 0.092854, 100),
         12: (0.000079, 0.303388, 0.006883, 0.032468, 85)}


def run_dir_of(out: Path, n: int) -> Path:
    return out / f"n_{n}"


def train_one(cfg: config.Config, run_dir: Path, progress: bool) -> None:
    """Train `cfg` in `run_dir`, resuming a run cut short; a finished run (summary.json) is kept."""
    if (run_dir / run.SUMMARY_FILE).exists():
        return
    if (run_dir / run.CHECKPOINT_FILE).exists():
        if run.load_run_config(run_dir) != cfg:
            raise SystemExit(f"{run_dir}: holds a run of another config; pick another --out")
        run.train(None, run_dir, resume=True, progress=progress)
        return
    shutil.rmtree(run_dir, ignore_errors=True)  # cut before its first checkpoint: start again
    run.train(cfg, run_dir, progress=progress)


def member_dirs(sweep_dir: Path, points: list[int]) -> dict[int, Path]:
    """n -> the run directory of the sweep member whose config reads 36 + 2n features, for each n of
    `points` (read from the members' configs, whatever order the sweep holds them in)."""
    found = {}
    for member in sorted((sweep_dir / sweep.MEMBERS_DIR).iterdir()):
        features = run.load_run_config(member).agent.obs_features
        found.update({n: member for n in points if obs_features(n) == features})
    return found


def train_one_program(cfg: config.Config, points: list[int], out: Path) -> dict[int, Path]:
    """Every n of `points` as a member of one sweep over agent.obs_features in out/sweep/, `cfg`
    (with train.keep_best on: a sweep has no in-run stop) observing max(points) points; a finished
    sweep of the same config and the same n is kept. Returns n -> the member's run directory."""
    if cfg.agent.obs_features:
        raise SystemExit("--one-program sets agent.obs_features for each n; do not --set it")
    cfg = config.replace(cfg, train={"keep_best": True})
    grid = [obs_features(n) for n in points]
    sweep_dir = out / SWEEP_DIR
    if (sweep_dir / sweep.SUMMARY_FILE).exists():
        summary = json.loads((sweep_dir / sweep.SUMMARY_FILE).read_text(encoding="utf-8"))
        if run.load_run_config(sweep_dir) != cfg or summary["grid"] != {"agent.obs_features": sorted(grid)}:
            raise SystemExit(f"{sweep_dir}: holds a sweep of another config or other n; pick another --out")
    else:
        shutil.rmtree(sweep_dir, ignore_errors=True)  # cut before it finished: start again
        sweep.prepare_dir(sweep_dir, cfg)
        members = sweep.members(cfg, [cfg.train.seed], {"agent.obs_features": grid})
        summary, _ = sweep.train_sweep(cfg, members, sweep_dir)
        print(f"one program, {len(points)} members: compile {summary['compile_s']:.1f} s, "
              f"run {summary['run_s']:.1f} s")
    dirs = member_dirs(sweep_dir, points)
    if sorted(dirs) != sorted(points):
        raise SystemExit(f"{sweep_dir}: has no member for n = {sorted(set(points) - set(dirs))}")
    return dirs


def score_one(run_dir: Path, n: int, curves: jax.Array, seed: int) -> dict:
    """Table 3's row of the run of n points in `run_dir` on `curves` (N, P, 2); cached in
    run_dir/table3.json."""
    path = run_dir / ROW_FILE
    if path.exists():
        row = json.loads(path.read_text(encoding="utf-8"))
        if row.get("n") == n and row.get("seed") == seed and row.get("curves") == int(curves.shape[0]):
            return row
    _, trainer, agent_state = run.load_policy(run_dir)
    result = spherical_tables.follow_greedy(spherical_tables.eval_env(trainer), trainer.agent, agent_state, curves)
    row = {"n": n, "seed": seed, **spherical_tables.table3(result)}
    path.write_text(json.dumps(row, indent=1) + "\n", encoding="utf-8")
    return row


def format_rows(rows: list[dict]) -> str:
    """The table, ours beside the paper's (Error mean and fully traversed curves)."""
    lines = ["  n  fully traversed   Error min   Error max  Error mean   Error std   paper: mean  traversed"]
    for r in rows:
        stats = (f"{r['min']:10.6f}  {r['max']:10.6f}  {r['mean']:10.6f}  {r['std']:10.6f}" if r["fully_traversed"]
                 else f"{'-':>10}  {'-':>10}  {'-':>10}  {'-':>10}")
        paper = PAPER.get(r["n"])
        ref = f"{paper[2]:11.6f}  {paper[4]:9d}" if paper else f"{'-':>11}  {0:9d}"
        lines.append(f"{r['n']:3d}  {r['fully_traversed']:6d} / {r['curves']:<6d}  {stats}   {ref}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", required=True)
    parser.add_argument("--points", default=",".join(map(str, POINTS)), help="the values of n, comma-separated")
    parser.add_argument("--curves", type=int, default=100)
    parser.add_argument("--seed", type=int, default=spherical_tables.SEED)
    parser.add_argument("--one-program", action="store_true",
                        help="train every n as one member of a sweep, in one compiled program")
    parser.add_argument("--config", default=str(DEFAULT_CONFIG))
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.FIELD=VALUE")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    try:
        points = [int(v) for v in args.points.split(",") if v.strip()]
    except ValueError:
        parser.error(f"--points {args.points!r}: expected integers such as 1,3,7")
    if not points or args.curves < 1:
        parser.error("--points needs at least one n and --curves at least 1")
    if len(set(points)) != len(points):
        parser.error(f"--points {args.points!r}: each n once")
    out = Path(args.out)
    base = config.load(args.config, args.overrides)
    if base.env.name != "spherical":
        parser.error(f"{args.config}: env {base.env.name!r}, not spherical")
    try:  # every n is checked (1 <= n < curve points) before anything trains; no model is built here
        configs = {n: config.load(args.config, [*args.overrides, f"env.params.num_points={n}"]) for n in points}
        for cfg in configs.values():
            SphericalConfig(**cfg.env_params)
    except (config.ConfigError, TypeError, ValueError) as err:
        parser.error(str(err))
    curve_points = SphericalConfig(**base.env_params).curve_points
    out.mkdir(parents=True, exist_ok=True)
    keys = jax.random.split(jax.random.key(args.seed), args.curves)
    curves = spherical.random_curves(keys, curve_points)
    if args.one_program:
        run_dirs = train_one_program(configs[max(points)], points, out)
    else:
        run_dirs = {n: run_dir_of(out, n) for n in points}
        for n, cfg in configs.items():
            train_one(cfg, run_dirs[n], progress=not args.no_progress)
    rows = [score_one(run_dirs[n], n, curves, args.seed) for n in points]
    (out / ROW_FILE).write_text(json.dumps({"seed": args.seed, "rows": rows}, indent=1) + "\n", encoding="utf-8")
    how = "members of one program" if args.one_program else "one run per n"
    print(f"Table 3: {args.curves} held-out random curves (key {args.seed}), DDPG, {how}")
    print(format_rows(rows))
    return rows


if __name__ == "__main__":
    main()
