"""Sample efficiency of a run or a sweep: training episodes and env steps to its criterion.

    python -m experiments.sample_efficiency RUN_OR_SWEEP_DIR [...] [--out FILE]

For each directory, from the per-chunk rows the loop writes (a run's `metrics.jsonl`, a sweep's
`metrics.json` per member) and its config (`config.toml`: `train.stop_success`):

  * `to_stop`: the run's training episodes and env steps to the end of the first chunk whose
    greedy check met `train.stop_success` (the stop of a run; for a sweep member, its
    `env_steps_to_criterion`), or null where no chunk did;
  * `first_success`: the first chunk with a successful *training* episode (for the balancer, a
    training episode at the flag: the thesis's count, seeds/003 Fig. 12, whose curve is the
    training episodes' distance): the run's episodes before that chunk and through it, and its env
    steps through it. The loop reports episodes per chunk, so this is a bracket, not the episode
    itself: the first successful episode is one of episodes_before + 1 .. episodes_through;
  * `window_reached`: where the config has `train.stop_train_success`, the run's episodes and env
    steps through the first iteration whose training window reached it (the loop's
    train_window_reached_*, exact to the iteration). With `train.train_window` = `train.num_envs`
    and `stop_train_success` = 1 / num_envs (the balancer_*_thesis.toml configs), that is the
    first iteration with a successful training episode: the thesis's count, to within the episodes
    that ended in that one iteration;
  * `kept`: the chunk whose policy the run keeps (the last, or with `train.keep_best` the best by
    its greedy check) and the episodes and env steps through it: what the committed policy cost.

Prints one JSON document {directory name: {"stop_success", "members": [...]}} (a run is one
member) and writes it to --out.
"""

from __future__ import annotations

import argparse
import json
import math
import tomllib
from pathlib import Path


def _at_least(value: float, threshold: float) -> bool:
    # jaxrl_robots.config.at_least, without importing JAX: float32 in-run means meet their threshold
    return value >= threshold - 1e-5 * max(1.0, abs(threshold))


def _check_score(row: dict) -> tuple[float, float]:
    # jaxrl_robots.run.check_score, without importing JAX: greedy success, then greedy mean return
    return float(row["eval_success_rate"]), float(row.get("eval_mean_return", 0.0))


def efficiency(rows: list[dict], stop_success: float, keep_best: bool = False) -> dict:
    """Episodes and env steps to the criterion from per-chunk rows (each with env_steps, episodes
    (that chunk's), train_success_rate, eval_success_rate, with keep_best eval_mean_return), in
    chunk order."""
    episodes = 0.0
    first = to_stop = kept = None
    for row in rows:
        before = episodes
        episodes += float(row["episodes"])
        if kept is None or not keep_best or _check_score(row) > _check_score(kept[0]):  # the earliest of equals
            kept = (row, {"chunk": int(row.get("chunk", rows.index(row))), "episodes": episodes,
                          "env_steps": float(row["env_steps"])})
        successes = float(row["train_success_rate"]) * float(row["episodes"])
        if first is None and successes >= 0.5:
            first = {"chunk": int(row.get("chunk", rows.index(row))), "episodes_before": before,
                     "episodes_through": episodes, "env_steps_through": float(row["env_steps"])}
        if to_stop is None and stop_success > 0 and _at_least(float(row["eval_success_rate"]), stop_success):
            to_stop = {"chunk": int(row.get("chunk", rows.index(row))), "episodes": episodes,
                       "env_steps": float(row["env_steps"])}
    window = next(({"chunk": int(row.get("chunk", i)), "episodes": float(row["train_window_reached_episodes"]),
                    "env_steps": float(row["train_window_reached_env_steps"])}
                   for i, row in enumerate(rows) if float(row.get("train_window_reached_episodes", -1.0)) >= 0), None)
    return {"to_stop": to_stop, "first_success": first, "window_reached": window,
            "kept": None if kept is None else kept[1], "episodes": episodes,
            "env_steps": float(rows[-1]["env_steps"]) if rows else 0.0}


def _train_settings(directory: Path) -> tuple[float, bool]:
    """`train.stop_success` and `train.keep_best` of the directory's config.toml (0 and false without one)."""
    path = directory / "config.toml"
    train = tomllib.loads(path.read_text()).get("train", {}) if path.exists() else {}
    return float(train.get("stop_success", 0.0)), bool(train.get("keep_best", False))


def member_rows(metrics: dict, member: int) -> list[dict]:
    """A sweep's metrics.json ({"metrics": {name: [member][chunk]}}) as one member's chunk rows."""
    table = metrics["metrics"]
    chunks = len(table["env_steps"][member])
    return [{"chunk": c, **{name: values[member][c] for name, values in table.items()}} for c in range(chunks)]


def of_directory(directory: Path) -> dict:
    """`efficiency` of a run directory (metrics.jsonl) or of each member of a sweep (metrics.json)."""
    stop, keep_best = _train_settings(directory)
    if (directory / "metrics.jsonl").exists():
        rows = [json.loads(line) for line in (directory / "metrics.jsonl").read_text().splitlines() if line.strip()]
        return {"stop_success": stop, "members": [efficiency(rows, stop, keep_best)]}
    metrics = json.loads((directory / "metrics.json").read_text())
    members = len(metrics["metrics"]["env_steps"])
    return {"stop_success": stop,
            "members": [efficiency(member_rows(metrics, i), stop, keep_best) for i in range(members)]}


def main(argv: list | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m experiments.sample_efficiency",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("dirs", nargs="+")
    parser.add_argument("--out")
    args = parser.parse_args(argv)
    report = {Path(d).resolve().name: of_directory(Path(d)) for d in args.dirs}
    text = json.dumps(report, indent=1, allow_nan=False, default=lambda v: None if math.isnan(v) else v)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    return report


if __name__ == "__main__":
    main()
