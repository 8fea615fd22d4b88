"""`jaxrl-robots plot`: learning curves of several runs and sweeps on one figure.

Each argument is a run directory (metrics.jsonl: one curve) or a sweep directory (metrics.json:
one curve per grid point, over its seeds). The figure has two panels, the greedy check's success
rate (or mean return) against env steps and against wall time. A sweep's grid point is drawn as
the interquartile mean over its seeds with a percentile-bootstrap 95 % band of that IQM (the
statistics of `sweep.aggregate`, per chunk). A sweep's members ran as one program and have no
per-chunk wall times: its wall-time axis spreads the program's run time (summary.json `run_s`)
evenly over the chunks, after its compile time.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from jaxrl_robots.config import ConfigError

METRICS = {"success": ("eval_success_rate", "greedy success rate"),
           "return": ("eval_mean_return", "greedy mean return")}
BOOTSTRAP_RESAMPLES = 1000
BOOTSTRAP_SEED = 0


@dataclasses.dataclass(frozen=True)
class Curve:
    """One line of the figure: C chunks.

    env_steps, wall_s: (C,) float64; centre: (C,) the run's value or the IQM over seeds;
    low, high: (C,) the bootstrap band, equal to centre for a single run; seeds: members in it.
    """

    label: str
    env_steps: np.ndarray
    wall_s: np.ndarray | None
    centre: np.ndarray
    low: np.ndarray
    high: np.ndarray
    seeds: int


def iqm_band(values: np.ndarray, resamples: int = BOOTSTRAP_RESAMPLES, seed: int = BOOTSTRAP_SEED
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """IQM over seeds and its percentile-bootstrap 95 % interval, per chunk.

    values: (K, C) float, K seeds. Returns (centre, low, high), each (C,). Resampling the seeds
    from a fixed numpy RNG, the same every call; the IQM drops floor(K / 4) values at each end,
    as `sweep.interquartile_mean`.
    """
    from jaxrl_robots.sweep import interquartile_mean

    values = np.asarray(values, np.float64)
    k = values.shape[0]
    centre = np.asarray([interquartile_mean(values[:, c]) for c in range(values.shape[1])])
    if k == 1:
        return centre, centre, centre
    rng = np.random.default_rng(seed)
    draws = np.sort(values[rng.integers(0, k, size=(resamples, k))], axis=1)  # (R, K, C)
    cut = k // 4
    iqms = draws[:, cut:k - cut].mean(axis=1)  # (R, C)
    low, high = np.percentile(iqms, [2.5, 97.5], axis=0)
    return centre, low, high


def run_curve(run_dir: Path, key: str) -> Curve:
    """The curve of a run directory's metrics.jsonl."""
    from jaxrl_robots.run import read_metrics

    rows = read_metrics(run_dir)
    if not rows:
        raise ConfigError(f"{str(run_dir)!r}: metrics.jsonl has no rows")
    values = np.asarray([r[key] for r in rows], np.float64)
    wall = np.asarray([r["wall_s"] for r in rows], np.float64) if all("wall_s" in r for r in rows) else None
    return Curve(label=run_dir.name, env_steps=np.asarray([r["env_steps"] for r in rows], np.float64), wall_s=wall,
                 centre=values, low=values, high=values, seeds=1)


def sweep_curves(sweep_dir: Path, key: str) -> list[Curve]:
    """One curve per grid point of a sweep directory (metrics.json, summary.json)."""
    from jaxrl_robots.sweep import point_label

    data = json.loads((sweep_dir / "metrics.json").read_text(encoding="utf-8"))
    metrics = {k: np.asarray(v, np.float64) for k, v in data["metrics"].items()}
    if key not in metrics:
        raise ConfigError(f"{str(sweep_dir)!r}: metrics.json has no {key!r}")
    summary_path = sweep_dir / "summary.json"
    summary = json.loads(summary_path.read_text(encoding="utf-8")) if summary_path.is_file() else {}
    num_chunks = metrics[key].shape[1]
    wall = None
    if "run_s" in summary:
        wall = summary.get("compile_s", 0.0) + summary["run_s"] * np.arange(1, num_chunks + 1) / num_chunks
    groups: dict[str, list[int]] = {}
    for i, member in enumerate(data["members"]):
        groups.setdefault(point_label(member["values"]), []).append(i)
    curves = []
    for label, index in groups.items():
        centre, low, high = iqm_band(metrics[key][index])
        name = sweep_dir.name if not member_values(data, index[0]) else f"{sweep_dir.name} {label}"
        curves.append(Curve(label=f"{name} (IQM of {len(index)} seeds)", env_steps=metrics["env_steps"][index[0]],
                            wall_s=wall, centre=centre, low=low, high=high, seeds=len(index)))
    return curves


def member_values(data: dict, member: int) -> dict:
    """The swept values of one member of a sweep's metrics.json ({} for a seeds-only sweep)."""
    return data["members"][member]["values"]


def load_curves(dirs: Sequence[str | Path], key: str) -> list[Curve]:
    """The curves of run and sweep directories, in argument order."""
    curves = []
    for d in dirs:
        path = Path(d)
        if (path / "metrics.json").is_file():
            curves += sweep_curves(path, key)
        elif (path / "metrics.jsonl").is_file():
            curves.append(run_curve(path, key))
        else:
            raise ConfigError(f"{str(d)!r} is neither a run directory (metrics.jsonl) nor a sweep directory "
                              "(metrics.json)")
    return curves


def plot_runs(dirs: Sequence[str | Path], out: str | Path, metric: str = "success") -> dict:
    """Draw the curves of `dirs` against env steps and wall time into `out`; returns what was drawn."""
    from jaxrl_robots.plots import plt

    if metric not in METRICS:
        raise ConfigError(f"--metric {metric!r}: must be one of {', '.join(METRICS)}")
    key, ylabel = METRICS[metric]
    curves = load_curves(dirs, key)
    fig, (ax_steps, ax_wall) = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for i, curve in enumerate(curves):
        colour = f"C{i % 10}"
        for ax, x in ((ax_steps, curve.env_steps), (ax_wall, curve.wall_s)):
            if x is None:
                continue
            ax.plot(x, curve.centre, color=colour, label=curve.label, marker="." if len(x) < 40 else None)
            if curve.seeds > 1:
                ax.fill_between(x, curve.low, curve.high, color=colour, alpha=0.2, linewidth=0)
    ax_steps.set_xlabel("env steps")
    ax_wall.set_xlabel("wall time, s")
    ax_steps.set_ylabel(ylabel)
    for ax in (ax_steps, ax_wall):
        ax.grid(alpha=0.3)
        if metric == "success":
            ax.set_ylim(-0.02, 1.02)
    ax_steps.legend(loc="best", fontsize=8)
    fig.suptitle(f"{ylabel}: sweeps as IQM over seeds with a bootstrap 95 % band")
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return {"out": str(out), "metric": key,
            "curves": [{"label": c.label, "seeds": c.seeds, "chunks": int(len(c.centre)),
                        "final": float(c.centre[-1])} for c in curves]}
