"""Learning-curve figures (matplotlib, headless)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _finish(fig, ax, path: str | Path, title: str, xlabel: str, ylabel: str, legend_loc: str = "lower right",
            ymax: float = 1.0, **legend_kwargs) -> None:
    """Label the axes (y from 0 to `ymax`: 1 for a success rate), save the figure to `path`, close it."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_ylim(-0.02 * ymax, 1.02 * ymax)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc=legend_loc, **legend_kwargs)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_learning_curve(rows: Sequence[dict], path: str | Path, title: str) -> None:
    """Success rate vs training episodes, from the per-chunk rows of metrics.jsonl: the chunk's
    training episodes, its training window (the last train.train_window episodes at the chunk's
    end, seeds/000 Fig. 2's metric; rows from before that metric have none) and the greedy check."""
    episodes = np.cumsum([r["episodes"] for r in rows])
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(episodes, [r["train_success_rate"] for r in rows], label="training (exploring), chunk")
    if all("train_window_success" in r for r in rows):
        ax.plot(episodes, [r["train_window_success"] for r in rows], label="training window (last K episodes)")
    ax.plot(episodes, [r["eval_success_rate"] for r in rows], label="greedy evaluation")
    _finish(fig, ax, path, title, "training episodes", "success rate")


def plot_compare(groups: dict[str, Sequence[Sequence[dict]]], path: str | Path, title: str, key: str,
                 ylabel: str | None = None) -> None:
    """Mean and min-max spread over seeds of `key` vs training episodes, one line per group.

    groups: name -> list (one per seed) of per-chunk metric rows. Seeds are put on a common
    episode grid by linear interpolation, since their episode counts per chunk differ.
    """
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for name, runs in groups.items():
        curves = [(np.cumsum([r["episodes"] for r in rows]), np.array([r[key] for r in rows])) for rows in runs]
        top = min(c[0][-1] for c in curves)
        grid = np.linspace(0, top, 200)
        ys = np.stack([np.interp(grid, x, y) for x, y in curves])
        line = ax.plot(grid, ys.mean(0), label=f"{name} (mean of {len(runs)} seeds)")[0]
        ax.fill_between(grid, ys.min(0), ys.max(0), color=line.get_color(), alpha=0.2)
    _finish(fig, ax, path, title, "training episodes", ylabel or key.replace("_", " "))


def plot_sweep(env_steps: np.ndarray, curves: dict[str, np.ndarray], path: str | Path, title: str,
               ylabel: str = "greedy success rate", ymax: float = 1.0, xlabel: str = "env steps per member") -> None:
    """A greedy metric vs env steps per grid point (or algorithm): mean and min-max spread over seeds.

    env_steps: (num_chunks,), the same for every member (or another common x, named by `xlabel`);
    curves: label -> (num_seeds, num_chunks) values (greedy success rates by default; `ylabel` and
    `ymax` for another metric), or label -> (x, values) for a curve with its own x.
    """
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for name, ys in curves.items():
        xs, ys = ys if isinstance(ys, tuple) else (env_steps, ys)
        ys = np.asarray(ys)
        line = ax.plot(xs, ys.mean(0), marker="." if len(xs) < 20 else None,
                       label=f"{name} (mean, min-max of {len(ys)} seeds)")[0]
        ax.fill_between(xs, ys.min(0), ys.max(0), color=line.get_color(), alpha=0.2)
    _finish(fig, ax, path, title, xlabel, ylabel, "best", ymax=ymax, fontsize="small")


def plot_sensitivity(panels: Sequence[dict], path: str | Path, title: str) -> None:
    """Final metrics against the value of one swept hyper-parameter: a row of panels per metric,
    a column per swept field.

    panels: one dict per (metric, field) with "field" (x label), "metric" (y label), "row", "col",
    "log_x" (bool), "ymax" (float, or None for a free y range) and "series": label -> (xs (P,),
    per_seed (P, S)), one line per combination of the other swept fields. Each point is the mean over
    the seeds, with every seed drawn as a dot.
    """
    rows = 1 + max(p["row"] for p in panels)
    cols = 1 + max(p["col"] for p in panels)
    fig, axes = plt.subplots(rows, cols, figsize=(4.5 * cols, 3.2 * rows), squeeze=False)
    for p in panels:
        ax = axes[p["row"]][p["col"]]
        for label, (xs, per_seed) in p["series"].items():
            xs, per_seed = np.asarray(xs, np.float64), np.asarray(per_seed, np.float64)
            mean = f"mean of {per_seed.shape[1]} seeds"
            line = ax.plot(xs, per_seed.mean(1), marker="o", label=f"{label} ({mean})" if label else mean)[0]
            ax.plot(np.repeat(xs, per_seed.shape[1]), per_seed.ravel(), ".", color=line.get_color(), alpha=0.35)
        if p["log_x"]:
            ax.set_xscale("log")
        ticks = sorted({float(x) for xs, _ in p["series"].values() for x in xs})
        ax.set_xticks(ticks, [f"{x:g}" for x in ticks])  # the swept values, not log decades
        ax.minorticks_off()
        if p["ymax"] is not None:
            ax.set_ylim(-0.02 * p["ymax"], 1.02 * p["ymax"])
        ax.set_xlabel(p["field"])
        ax.set_ylabel(p["metric"])
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize="small")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
