"""bench/REPORT.md and its figures, regenerated from the JSON records in bench/results/.

    python -m bench.report [--results bench/results] [--out bench/REPORT.md]

Each file is recognised by its content, not its name: the older per-study layouts (env-only
throughput, time to result, CartPole against peers, Fig. 14, the Panda tune study) and the unified
`<device>-<date>.json` (keys `env_throughput`, `sweep_efficiency`, `brax_peers`, `scaling`). Keys and fields the report
does not know are skipped, never fatal; a file it cannot read is listed as such. Figures go to
`figures/` beside the report (matplotlib, Agg backend). Every table names the file it came from.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
import statistics
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

DEFAULT_RESULTS = Path(__file__).resolve().parent / "results"
DEFAULT_OUT = Path(__file__).resolve().parent / "REPORT.md"
THROUGHPUT_FIGURE = "env_throughput.png"
SWEEP_FIGURE = "sweep_efficiency.png"
NOT_MEASURED = "not measured"


@dataclasses.dataclass(frozen=True)
class Source:
    """One JSON file of the results folder: its name, its parsed content and the layout recognised."""

    name: str
    data: dict
    layout: str  # "unified", "floor", "env_throughput", "time_to_result", "vs_peers", "fig14", "tune" or "unknown"


@dataclasses.dataclass(frozen=True)
class Throughput:
    """Env-only steps/s of one env on one device, from one file, with the references timed beside it."""

    env: str
    device: str
    source: str
    records: tuple[dict, ...]  # each with num_envs, env_steps_per_s and maybe compile_s, sorted by N
    references: tuple[tuple[str, float], ...]  # (label, env steps/s) of C / numpy, timed once in the same run
    per_size: tuple[str, ...]  # references timed at each record's N (gymnax), in record["references"][name]
    notes: tuple[str, ...]  # sizes that failed, references not measured
    substeps: int | None  # physics steps per env step, where the env has physics
    unified: bool  # from a unified <device>-<date>.json (newer than the per-study files)


# ---- reading: small defensive getters, one recogniser -------------------------------------------


def number(value) -> float | None:
    """value as a float if it is a number (not a bool), else None."""
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else None


def field(d, *path, default=None):
    """d[path[0]][path[1]]...; `default` where any step is missing or not a dict."""
    for key in path:
        if not isinstance(d, dict) or key not in d:
            return default
        d = d[key]
    return d


def as_list(value) -> list:
    return value if isinstance(value, list) else []


def as_dict(value) -> dict:
    return value if isinstance(value, dict) else {}


# the sections `python -m bench` writes
UNIFIED_SECTIONS = ("env_throughput", "sweep_efficiency", "brax_peers", "scaling")


def section_of(data: dict, key: str) -> dict:
    """data[key] where it is a dict (a unified file's section), else {}."""
    value = data.get(key) if isinstance(data, dict) else None
    return value if isinstance(value, dict) else {}


def layout_of(data) -> str:
    if not isinstance(data, dict):
        return "unknown"
    if any(key in data for key in UNIFIED_SECTIONS):
        return "unified"
    if isinstance(data.get("floor"), dict):
        return "floor"
    if isinstance(data.get("mjx"), list) or (isinstance(data.get("records"), list) and "numpy_host_cpu" in data):
        return "env_throughput"
    if isinstance(data.get("table"), list) and isinstance(data.get("runs"), list):
        return "vs_peers"
    if isinstance(data.get("runs"), list) and "config" in data:
        return "time_to_result"
    if isinstance(data.get("algos"), dict):
        return "fig14"
    if isinstance(data.get("variants"), dict):
        return "tune"
    return "unknown"


def load_sources(folder: Path) -> list[Source]:
    """Every *.json in `folder`, sorted by name; unreadable ones come back with layout "unknown"."""
    sources = []
    for path in sorted(Path(folder).glob("*.json")):
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            data = {}
        sources.append(Source(path.name, data if isinstance(data, dict) else {}, layout_of(data)))
    return sources


def recency(name: str, unified: bool) -> tuple:
    """Sort key, oldest first: the per-study files before the unified ones, then by the date in the name."""
    date = re.search(r"\d{4}-\d{2}-\d{2}", name)
    return (unified, date.group(0) if date else "", name)


def clean_records(records) -> tuple[dict, ...]:
    """Records that have a size and a rate, sorted by size; others are dropped."""
    ok = [r for r in records or [] if isinstance(r, dict) and number(r.get("num_envs")) and
          number(r.get("env_steps_per_s"))]
    return tuple(sorted(ok, key=lambda r: r["num_envs"]))


# Reference names of the unified files -> the labels the older files' references get here.
NUMPY, ROLLOUT = "numpy, host CPU", "MuJoCo C mujoco.rollout"  # the references the targets compare with
REFERENCE_NAMES = {"mujoco_c_1_thread": "MuJoCo C mj_step, 1 thread", "mujoco_rollout": ROLLOUT,
                   "numpy_host_cpu": NUMPY, "numpy_single_env_host_cpu": "numpy one env at a time, host CPU"}


def reference_label(name: str, value: dict) -> str:
    name = REFERENCE_NAMES.get(name, name)
    extras = [f"{int(value['threads'])} threads" if number(value.get("threads")) else "",
              f"N = {int(value['num_envs'])}" if number(value.get("num_envs")) else ""]
    return ", ".join([name] + [e for e in extras if e])


def unified_references(refs) -> tuple[tuple[str, float], ...]:
    """{name: rate} or {name: {env_steps_per_s, threads?, num_envs?}} -> ((label, rate), ...)."""
    out = []
    for name, value in (refs or {}).items() if isinstance(refs, dict) else ():
        if number(value):
            out.append((str(name), float(value)))
        elif isinstance(value, dict) and number(value.get("env_steps_per_s")):
            out.append((reference_label(str(name), value), float(value["env_steps_per_s"])))
    return tuple(out)


def old_throughput(source: Source) -> Throughput:
    """The per-env layouts: panda_env_throughput-* (records, numpy) and *_throughput_* (mjx, C)."""
    d = source.data
    env = re.match(r"^([a-z0-9]+?)(?:_env)?_throughput", source.name)
    refs = []
    if number(field(d, "numpy_host_cpu", "env_steps_per_s")):
        refs.append((reference_label(NUMPY, d["numpy_host_cpu"]), d["numpy_host_cpu"]["env_steps_per_s"]))
    if number(field(d, "c_mj_step_1_thread", "env_steps_per_s")):
        refs.append(("MuJoCo C mj_step, 1 thread", d["c_mj_step_1_thread"]["env_steps_per_s"]))
    if number(field(d, "c_rollout", "env_steps_per_s")):
        refs.append((reference_label(ROLLOUT, d["c_rollout"]), d["c_rollout"]["env_steps_per_s"]))
    substeps = number(d.get("substeps"))
    return Throughput(env=env.group(1) if env else source.name, device=str(d.get("device", "unknown device")),
                      source=source.name, records=clean_records(d.get("records", d.get("mjx"))),
                      references=tuple(refs), per_size=(), notes=(), substeps=int(substeps) if substeps else None,
                      unified=False)


def size_reference(record: dict, name: str) -> float | None:
    """env steps/s of reference `name` timed at this record's N, if it was."""
    return number(field(record, "references", name, "env_steps_per_s"))


def unified_notes(once: dict, records: list) -> tuple[str, ...]:
    """What did not give a number: failed sizes, references not installed or failed."""
    notes = [f"N = {r.get('num_envs', '?')} failed: {str(r['error']).splitlines()[0][:120]}"
             for r in records if isinstance(r, dict) and "error" in r]
    per_record = [field(r, "references") for r in records if isinstance(field(r, "references"), dict)]
    for refs in [once, *per_record]:
        for name, value in refs.items():
            if isinstance(value, str) or (isinstance(value, dict) and "error" in value):
                reason = value if isinstance(value, str) else str(value["error"]).splitlines()[0][:120]
                notes.append(f"{REFERENCE_NAMES.get(name, name)}: {reason}")
    return tuple(dict.fromkeys(notes))  # once each, in order


def unified_throughputs(source: Source) -> list[Throughput]:
    out = []
    for env, entry in section_of(source.data, "env_throughput").items():
        if not isinstance(entry, dict):
            continue
        once, records = as_dict(entry.get("references")), as_list(entry.get("records"))
        good = clean_records(records)
        per_size = tuple(dict.fromkeys(name for r in good for name in as_dict(r.get("references"))
                                       if name not in once and size_reference(r, name)))
        substeps = number(entry.get("substeps")) or number(field(entry, "header", "substeps"))
        out.append(Throughput(env=str(env), device=str(field(entry, "header", "device", default="unknown device")),
                              source=source.name, records=good, references=unified_references(once),
                              per_size=per_size, notes=unified_notes(once, records),
                              substeps=int(substeps) if substeps else None, unified=True))
    return out


def throughputs(sources: Sequence[Source]) -> list[Throughput]:
    out = []
    for s in sources:
        if s.layout == "env_throughput":
            out.append(old_throughput(s))
        elif s.layout == "unified":
            out += unified_throughputs(s)
    return [t for t in out if t.records]


# ---- formatting ---------------------------------------------------------------------------------


def rate(x: float | None) -> str:
    """14.1 k, 88.7 M, 1.20 G: three significant figures and a prefix."""
    if x is None:
        return "-"
    for scale, prefix in ((1e9, " G"), (1e6, " M"), (1e3, " k")):
        if abs(x) >= scale:
            return f"{x / scale:.3g}{prefix}"
    return f"{x:.3g}"


def ratio_text(x: float) -> str:
    """140, 7.52, 0.0224: whole numbers from 100 up, else three significant figures."""
    return f"{x:.0f}" if abs(x) >= 100 else f"{x:.3g}"


def sig(x: float | None) -> str:
    return "-" if x is None else f"{x:.3g}"


def secs(x: float | None) -> str:
    return "-" if x is None else f"{x:.1f}"


def table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def caption(source: str, device: str, note=None) -> str:
    text = f"`{source}`, {device}"
    return text + (f". Note in the file: {note}" if isinstance(note, str) and note else "")


def median(values: Sequence[float]) -> float | None:
    values = [v for v in values if v is not None]
    return statistics.median(values) if values else None


# ---- sections -----------------------------------------------------------------------------------


def section_preface(sources: Sequence[Source]) -> str:
    rows = []
    for s in sources:
        devices = sorted({str(v) for v in [s.data.get("device"), *(
            field(e, "header", "device") for key in UNIFIED_SECTIONS
            for e in section_of(s.data, key).values() if isinstance(e, dict))] if v})
        skipped = sorted(k for k in s.data if k not in UNIFIED_SECTIONS) if s.layout == "unified" else []
        what = s.layout + (f" (keys not read: {', '.join(skipped)})" if skipped else "")
        rows.append([f"`{s.name}`", ", ".join(devices) or "unknown device", what])
    return "\n\n".join([
        "# Benchmark report",
        "Generated by `python -m bench.report` from the JSON files in `bench/results/`; edit those, not this "
        "page. Env-only throughput is env steps per second of one compiled `lax.scan` of random-action, "
        "auto-reset steps, the best of 3 timed calls, with the first call (compile included) apart. Time to "
        "result is wall time to a config's stop criterion, compile included. Every ratio against a peer or a "
        "reference (MuJoCo C, numpy, rejax, SB3) compares numbers taken in one run on one machine (on a GPU "
        "machine, possibly the GPU against its host's CPU); ratios across files are not made. The device of "
        "each number is the `device` field of its file (`cpu` so far is the 2-core CI-like machine, often "
        "shared: treat its wall times as +-30 %).",
        table(["file", "device", "layout"], rows),
    ])


def throughput_table(t: Throughput) -> str:
    header = ["N", "env steps/s", "compile s"]
    if t.substeps:
        header.append(f"physics steps/s (x {t.substeps})")
    header += [f"x {label}" for label, _ in t.references]
    for name in t.per_size:
        header += [f"{name} env steps/s (same N)", f"x {name}"]
    rows = []
    for r in t.records:
        row = [f"{int(r['num_envs'])}", rate(r["env_steps_per_s"]), secs(number(r.get("compile_s")))]
        if t.substeps:
            row.append(rate(r["env_steps_per_s"] * t.substeps))
        row += [ratio_text(r["env_steps_per_s"] / ref) for _, ref in t.references]
        for name in t.per_size:
            ref = size_reference(r, name)
            row += [rate(ref), "-" if ref is None else ratio_text(r["env_steps_per_s"] / ref)]
        rows.append(row)
    refs = "; ".join(f"{label}: {rate(ref)} env steps/s" for label, ref in t.references) or "none timed once"
    notes = "".join(f" {note}." for note in t.notes)
    return "\n\n".join([f"### {t.env}: {caption(t.source, t.device)}", table(header, rows),
                        f"References timed in the same run: {refs}.{notes} Compile s is the first call, "
                        "compile included."])


def save_figure(fig, path: Path) -> None:
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_throughput(items: Sequence[Throughput], path: Path) -> None:
    fig, ax = plt.subplots(figsize=(8, 5))
    pairs = [(t.env, t.device) for t in items]
    for i, t in enumerate(items):
        colour = f"C{i % 10}"
        label = f"{t.env}, {t.device}" + (f" ({t.source})" if pairs.count((t.env, t.device)) > 1 else "")
        ax.plot([r["num_envs"] for r in t.records], [r["env_steps_per_s"] for r in t.records], "o-", color=colour,
                label=label)
        for label, ref in t.references:
            ax.axhline(ref, color=colour, linestyle="--", linewidth=0.8, alpha=0.7)
            ax.annotate(label, (t.records[0]["num_envs"], ref), color=colour, fontsize=6, va="bottom")
        for name in t.per_size:  # timed at each N: a dashed curve, not a line
            points = [(r["num_envs"], size_reference(r, name)) for r in t.records if size_reference(r, name)]
            ax.plot(*zip(*points, strict=True), "x--", color=colour, linewidth=0.8, label=f"{name}, {t.device}")
    ax.set(xscale="log", yscale="log", xlabel="N (parallel envs)", ylabel="env steps/s",
           title="Env-only throughput (dashed: references timed in the same run)")
    ax.grid(True, which="major", alpha=0.3)
    ax.legend(fontsize=7)
    save_figure(fig, path)


def section_throughput(items: Sequence[Throughput], figures: Path) -> str:
    parts = ["## Env-only throughput"]
    if not items:
        return "\n\n".join(parts + [f"{NOT_MEASURED}: no env-only records in the results folder."])
    plot_throughput(items, figures / THROUGHPUT_FIGURE)
    parts.append(f"![env steps/s against N]({figures.name}/{THROUGHPUT_FIGURE})")
    return "\n\n".join(parts + [throughput_table(t) for t in sorted(items, key=lambda t: (t.env, t.device.lower()))])


def time_to_result_table(s: Source) -> str:
    runs = [r for r in s.data["runs"] if isinstance(r, dict)]
    rows = [[str(r.get("seed", "-")), secs(number(r.get("command_wall_s"))),
             secs(number(r.get("in_run_time_to_target_s"))), rate(number(r.get("env_steps"))),
             "yes" if r.get("reached") else "no",
             "-" if number(field(r, "eval", "success_rate")) is None else f"{r['eval']['success_rate']:.2f}"]
            for r in runs]
    rows.append(["median", secs(median([number(r.get("command_wall_s")) for r in runs])),
                 secs(median([number(r.get("in_run_time_to_target_s")) for r in runs])),
                 rate(median([number(r.get("env_steps")) for r in runs])),
                 f"{sum(bool(r.get('reached')) for r in runs)} / {len(runs)}", ""])
    header = ["seed", "command wall s", "in-run time to criterion s", "env steps", "reached", "held-out success"]
    title = f"### `{s.data.get('config', '?')}`: {caption(s.name, s.data.get('device', '?'), s.data.get('note'))}"
    return "\n\n".join([title, table(header, rows), "No peer in this run: no ratio."])


def vs_peers_table(s: Source) -> str:
    seeds = [x for x in as_list(s.data.get("seeds")) if isinstance(x, int)]
    runs = [r for r in s.data["runs"] if isinstance(r, dict) and isinstance(r.get("seed"), int)]
    rows = []
    for row in (r for r in s.data["table"] if isinstance(r, dict)):
        mine = {r["seed"]: r for r in runs if r.get("impl") == row.get("impl")}
        cells = []
        for seed in seeds:
            t, steps = number(field(mine, seed, "time_to_500_s")), number(field(mine, seed, "steps_to_500"))
            cells.append(NOT_MEASURED if seed not in mine else "not reached" if t is None else
                         f"{t:.1f} ({rate(steps)})")
        ratio = number(row.get("time_ratio_vs_first_ours"))
        rows.append([str(row.get("impl", "?")), *cells, secs(number(row.get("median_time_to_500_s"))),
                     rate(number(row.get("median_steps_to_500"))),
                     f"{row.get('reached', '?')} / {row.get('runs', '?')}", "-" if ratio is None else f"{ratio:.2f}"])
    header = ["implementation", *(f"seed {x}: s (env steps)" for x in seeds), "median s", "median env steps",
              "reached", "time / ours (first row)"]
    return "\n\n".join([f"### CartPole-v1 to a greedy return of 500: {caption(s.name, s.data.get('device', '?'))}",
                        table(header, rows)])


def fig14_table(s: Source) -> str:
    rows = []
    for algo, entry in s.data["algos"].items():
        steps = as_list(field(entry, "steps_to_500"))
        rows.append([algo, " / ".join("not reached" if number(x) is None else rate(x) for x in steps),
                     secs(number(field(entry, "wall_s")))])
    title = f"### CartPole Fig. 14, fixed budget, seeds vmapped: {caption(s.name, s.data.get('device', '?'))}"
    return "\n\n".join([title, table(["algorithm", "env steps to 500, per seed", "wall s, all seeds (one program)"],
                                      rows)])


def tune_table(s: Source) -> str:
    rows = []
    for name, v in s.data["variants"].items():
        if not isinstance(v, dict):
            continue
        success = as_list(field(v, "metrics", "eval_success_rate"))
        last = [m[-1] for m in success if isinstance(m, list) and m and number(m[-1]) is not None]
        env_steps = as_list(field(v, "metrics", "env_steps"))
        first = as_list(env_steps[0]) if env_steps else []
        per_member = number(first[-1]) if first else None
        rows.append([name, ", ".join(map(str, as_list(v.get("overrides")))), str(len(as_list(v.get("members")))),
                     rate(per_member), secs(number(v.get("wall_s"))),
                     f"{statistics.mean(last):.3f} / {max(last):.3f}" if last else "-"])
    header = ["variant", "overrides", "members", "env steps per member", "wall s", "last greedy success, mean / max"]
    return "\n\n".join([f"### Panda tune study (vmapped sweeps): {caption(s.name, s.data.get('device', '?'))}",
                        table(header, rows)])


def section_training(sources: Sequence[Source]) -> str:
    makers = {"time_to_result": time_to_result_table, "vs_peers": vs_peers_table, "fig14": fig14_table,
              "tune": tune_table}
    parts = [makers[s.layout](s) for s in sources if s.layout in makers]
    return "\n\n".join(["## Training: time to result", *(parts or [f"{NOT_MEASURED}: no training records."])])


def sweep_entries(sources: Sequence[Source]) -> list[tuple[str, str, dict]]:
    """(source, name, entry) of every `sweep_efficiency` entry that has records."""
    out = []
    for s in sources:
        for name, entry in section_of(s.data, "sweep_efficiency").items():
            if isinstance(entry, dict) and isinstance(entry.get("records"), list):
                out.append((s.name, str(name), entry))
    return out


def sweep_table(source: str, name: str, entry: dict) -> str:
    records = sorted((r for r in entry["records"] if isinstance(r, dict) and number(r.get("num_members"))),
                     key=lambda r: r["num_members"])
    rows = [[str(int(r["num_members"])), secs(number(r.get("compile_s"))), sig(number(r.get("best_s"))),
             sig(number(r.get("s_per_member"))), rate(number(r.get("env_steps_per_s"))),
             "-" if number(r.get("efficiency")) is None else f"{r['efficiency']:.2f}"] for r in records]
    s = as_dict(entry.get("settings"))
    labels = {"num_envs": "N = {} envs", "env_steps_per_member": "{} env steps", "updates_per_env_step":
              "{} updates per env step", "batch_size": "batch {}", "replay": "{} replay"}
    plain = lambda v: (f"{int(v)}" if float(v).is_integer() else f"{v:.3g}") if number(v) is not None else v
    settings = ", ".join(text.format(plain(s[k])) for k, text in labels.items() if k in s)
    header = ["K", "compile s", "run s", "s per member", "env steps/s, all members", "efficiency K t(1) / t(K)"]
    return "\n\n".join([f"### {name}: {caption(source, field(entry, 'header', 'device', default='unknown device'))}",
                        table(header, rows), f"Per member: {settings or 'settings not recorded'}."])


def plot_sweep(entries: Sequence[tuple[str, str, dict]], path: Path) -> None:
    fig, ax = plt.subplots(figsize=(6, 4))
    largest = 1
    for _, name, entry in entries:
        points = sorted((r["num_members"], r["efficiency"]) for r in entry["records"] if isinstance(r, dict)
                        and number(r.get("num_members")) and number(r.get("efficiency")))
        if points:
            ax.plot(*zip(*points, strict=True), "o-", label=f"{name}, {field(entry, 'header', 'device', default='?')}")
            largest = max(largest, points[-1][0])
    ax.plot([1, largest], [1, largest], "k:", linewidth=0.8, label="K members for the price of one")
    ax.set(xscale="log", yscale="log", xlabel="K (members)", ylabel="K t(1) / t(K)", title="Sweep efficiency")
    ax.legend(fontsize=7)
    save_figure(fig, path)


def section_sweep(sources: Sequence[Source], figures: Path) -> str:
    entries = sweep_entries(sources)
    parts = ["## Sweep efficiency",
             "Cost of a vmapped sweep of K members (`python -m bench.sweep_efficiency`) against one run with the "
             "same env steps per member: efficiency K t(1) / t(K) is K when K members cost as much as one, 1 "
             "when they cost K separate runs. Each table gives N, updates per env step and batch size: they decide "
             "whether vmapping pays, as a member that already fills the device leaves little room for more."]
    if not entries:
        return "\n\n".join(parts + [f"{NOT_MEASURED}: no `sweep_efficiency` records in the results folder."])
    plot_sweep(entries, figures / SWEEP_FIGURE)
    parts.append(f"![sweep efficiency against K]({figures.name}/{SWEEP_FIGURE})")
    return "\n\n".join(parts + [sweep_table(*e) for e in entries])


def section_brax(sources: Sequence[Source]) -> str:
    """brax's own trainers on our envs (`python -m bench brax`): one row per `brax_peers` entry."""
    rows = []
    for src in sources:
        for name, e in section_of(src.data, "brax_peers").items():
            if not isinstance(e, dict):
                continue
            first = as_dict(e.get("first_eval_at_95"))
            first_text = (f"{rate(number(first.get('env_steps')))} steps, {secs(number(first.get('wall_s')))} s"
                          if first else "never")
            flag = number(e.get("flag_rate"))
            rows.append([str(e.get("algo", name)), str(e.get("env", "?")),
                         str(field(e, "header", "device", default="?")), str(e.get("brax", "?")),
                         rate(number(e.get("env_steps"))), secs(number(e.get("wall_s"))),
                         rate(number(e.get("env_steps_per_s"))), first_text, "-" if flag is None else f"{flag:.2f}",
                         "yes" if e.get("headline_met") else "no", f"`{src.name}`"])
    parts = ["## brax's trainers on our envs",
             "brax's own `sac.train` / `ppo.train` on `to_brax(env)` with brax's published settings "
             "(`python -m bench brax`, `bench/brax_peers.py`), judged by our greedy evaluation of the returned "
             "policy (100 episodes): the balancer's headline is the flag in at least 95 of them. Wall time includes "
             "compilation and brax's own evaluations; the first brax evaluation at >= 95 % flags is brax's, on its "
             "128 episodes."]
    if not rows:
        return "\n\n".join(parts + [f"{NOT_MEASURED}: no `brax_peers` records in the results folder."])
    header = ["algo", "env", "device", "brax", "env steps", "wall s", "env steps/s", "first brax eval >= 95 %",
              "our flag rate", "headline", "from"]
    return "\n\n".join(parts + [table(header, rows)])


def scaling_row(src: str, name: str, e: dict) -> list[str] | None:
    """One row of the scaling table: a `scaling` entry's two records (one device, all devices)."""
    records = sorted((r for r in as_list(e.get("records")) if isinstance(r, dict) and number(r.get("num_devices"))),
                     key=lambda r: r["num_devices"])
    if len(records) != 2:
        return None
    one, many = records
    if name.startswith("sweep_"):
        what = f"sweep of {e.get('num_members', '?')} members"
        times = f"{secs(number(one.get('run_s')))} / {secs(number(many.get('run_s')))} s run"
        diff = (f"params {sig(number(e.get('max_abs_param_difference')))}, "
                f"metrics {sig(number(e.get('max_abs_metric_difference')))}")
    else:
        what = "one run, envs sharded"
        def reach(r: dict) -> str:
            t = number(r.get("time_to_stop_success_s"))
            return "not reached" if t is None else f"{secs(t)} s"

        rates = [rate(number(r.get("env_steps_per_s"))) for r in (one, many)]
        times = f"{rates[0]} / {rates[1]} env steps/s; to the criterion {reach(one)} / {reach(many)}"
        diff = (f"greedy checks {sig(number(e.get('max_abs_check_difference')))} "
                f"over {e.get('chunks_compared', '?')} chunks")
    speedup = number(e.get("speedup"))
    return [what, str(e.get("config", "?")), " ".join(as_list(e.get("overrides"))) or "-",
            str(field(e, "header", "device", default="?")), f"1 / {int(many['num_devices'])}", times,
            "-" if speedup is None else f"{speedup:.2f}x", diff, f"`{src}`"]


def section_scaling(sources: Sequence[Source]) -> str:
    """One program on all devices against one device (`python -m bench scaling`)."""
    rows = [row for src in sources for name, e in section_of(src.data, "scaling").items()
            if isinstance(e, dict) and (row := scaling_row(src.name, str(name), e))]
    parts = ["## Scaling over devices",
             "`python -m bench scaling sweep|envs` runs one program on the first device and then on all of them, in "
             "one process: a sweep's member axis laid over the devices, or one run's N envs "
             "(`train.shard_envs`). The difference column is the largest absolute difference between the two "
             "(0 is bit-identical). On a CPU the devices are forced host devices sharing its cores: a rehearsal "
             "of the multi-GPU command (`bench/device_scaling.sh`), not a speed-up to expect."]
    if not rows:
        return "\n\n".join(parts + [f"{NOT_MEASURED}: no `scaling` records in the results folder."])
    header = ["what", "config", "overrides", "device", "devices", "one / all", "speed-up", "largest difference",
              "from"]
    return "\n\n".join(parts + [table(header, rows)])


# ---- targets ------------------------------------------------------------------------------------


PANDA = ("panda", "panda_reach")  # the per-study file's name and the registry's


def latest(items: Sequence[Throughput], envs: Sequence[str], on_device) -> Throughput | None:
    """The newest throughput of any of `envs` on a device that `on_device` accepts."""
    found = [t for t in items if t.env in envs and on_device(t.device)]
    return max(found, key=lambda t: recency(t.source, t.unified)) if found else None


def is_h100(device: str) -> bool:
    return "h100" in device.lower()


def is_cpu(device: str) -> bool:
    return device.lower() == "cpu"


def reference(t: Throughput, name: str) -> float | None:
    """env steps/s of the reference whose label starts with `name` (labels add threads, N)."""
    return next((ref for label, ref in t.references if label.startswith(name)), None)


def verdict(value: float | None, goal: float, strictly: bool = False) -> str:
    """"met" when value >= goal (> with `strictly`), "not met", or "not measured" when value is None."""
    if value is None:
        return NOT_MEASURED
    return "met" if value > goal or (value == goal and not strictly) else "not met"


def panda_targets(items: Sequence[Throughput]) -> list[list[str]]:
    rows = []
    gpu = latest(items, PANDA, is_h100)
    best = max(gpu.records, key=lambda r: r["env_steps_per_s"]) if gpu else None
    rows.append(["Panda env-only >= 1e9 env steps/s on the H100",
                 f"{rate(best['env_steps_per_s'])} at N = {int(best['num_envs'])}" if best else NOT_MEASURED,
                 f"`{gpu.source}`" if gpu else "-", verdict(best["env_steps_per_s"] if best else None, 1e9)])
    h200 = latest(items, PANDA, lambda d: "h200" in d.lower())
    if h200:  # context: the target names the H100; an H200 has more memory bandwidth (4.3 vs 3.0 TB/s copy)
        top = max(h200.records, key=lambda r: r["env_steps_per_s"])
        rows.append(["(context) the same on an H200, not the H100 the target names",
                     f"{rate(top['env_steps_per_s'])} at N = {int(top['num_envs'])}", f"`{h200.source}`",
                     f"{verdict(top['env_steps_per_s'], 1e9)} on the H200"])
    cpu = latest(items, PANDA, is_cpu)
    numpy_rate = reference(cpu, NUMPY) if cpu else None
    ratio = max(r["env_steps_per_s"] for r in cpu.records) / numpy_rate if cpu and numpy_rate else None
    measured = f"{ratio_text(ratio)}x" if ratio else NOT_MEASURED
    gpu_numpy = reference(gpu, NUMPY) if gpu else None
    if not ratio and best and gpu_numpy:  # context only: a ratio across devices does not decide the target
        cross = ratio_text(best["env_steps_per_s"] / gpu_numpy)
        measured += f" (the H100 run: JAX on the GPU {cross}x numpy on the host CPU)"
    rows.append(["Panda env-only >= 50x numpy on the CPU (JAX and the batched numpy step on the same CPU, same run)",
                 measured, f"`{cpu.source}`" if cpu else "-", verdict(ratio, 50)])
    return rows


def balancer_targets(items: Sequence[Throughput]) -> list[list[str]]:
    gpu = latest(items, ("balancer",), is_h100)
    at = next((r for r in gpu.records if r["num_envs"] == 65536), None) if gpu else None
    physics = at["env_steps_per_s"] * gpu.substeps if at and gpu.substeps else None
    rollout = reference(gpu, ROLLOUT) if gpu else None
    ratio = at["env_steps_per_s"] / rollout if at and rollout else None
    where = f"`{gpu.source}`" if gpu else "-"
    return [
        ["Balancer MJX >= 5e6 physics steps/s on the H100 at N = 65536",
         f"{rate(physics)} ({rate(at['env_steps_per_s'])} env steps/s x {gpu.substeps})" if physics else NOT_MEASURED,
         where, verdict(physics, 5e6)],
        ["Balancer MJX faster than MuJoCo C `mujoco.rollout` on the GPU host's cores (N = 65536)",
         f"{ratio_text(ratio)}x the rollout ({rate(rollout)} env steps/s)" if ratio else NOT_MEASURED, where,
         verdict(ratio, 1.0, strictly=True)],
    ]


def cartpole_targets(sources: Sequence[Source]) -> list[list[str]]:
    rows = []
    for label, on_device in (("CPU", is_cpu), ("H100", is_h100)):
        found = [s for s in sources if s.layout == "vs_peers" and on_device(str(s.data.get("device", "")))]
        s = max(found, key=lambda s: recency(s.name, False)) if found else None
        rejax = next((r for r in s.data["table"] if isinstance(r, dict) and
                      str(r.get("impl", "")).lower().startswith("rejax")), None) if s else None
        ratio = number(rejax.get("time_ratio_vs_first_ours")) if rejax else None
        rows.append([f"CartPole training >= 5x rejax in time to return 500, {label}",
                     f"{ratio:.2f}x (rejax time / {s.data['table'][0].get('impl', 'ours')} time)" if ratio
                     else NOT_MEASURED, f"`{s.name}`" if s else "-", verdict(ratio, 5.0)])
    return rows


def section_targets(items: Sequence[Throughput], sources: Sequence[Source]) -> str:
    rows = panda_targets(items) + balancer_targets(items) + cartpole_targets(sources)
    return "\n\n".join(["## Targets",
                        "Computed from the files above (where several files measure the same thing, the newest)."
                        " Env-only rates are the best of 3 calls; CartPole ratios are medians over seeds.",
                        table(["target", "measured", "from", "status"], rows)])


def section_floor(sources: Sequence[Source], items: Sequence[Throughput]) -> str:
    """The physical floor (`python -m bench floor`): per-env-step counts, the H100 rates they allow,
    and the best H100 rate measured so far as a fraction of them."""
    rows = []
    for s in sources:
        for name, e in section_of(s.data, "floor").items():
            ceiling = as_dict(field(e, "h100_ceiling_env_steps_per_s"))
            gpu = latest(items, PANDA if name in PANDA else (name,), is_h100)
            best = max((r["env_steps_per_s"] for r in gpu.records), default=None) if gpu else None

            shares = [f"{100 * best / v:.2g} %" if best and v else NOT_MEASURED
                      for v in (number(ceiling.get(k)) for k in ("memory_floor", "xla_traffic"))]
            ceilings = [rate(number(ceiling.get(k))) for k in ("memory_floor", "xla_traffic", "arithmetic")]
            rows.append([name, sig(number(e.get("flops_per_env_step"))),
                         sig(number(e.get("transcendentals_per_env_step"))),
                         sig(number(e.get("xla_bytes_accessed_per_env_step"))),
                         sig(number(e.get("state_bytes_per_env"))), " / ".join(ceilings),
                         f"{rate(best)} (`{gpu.source}`)" if best else NOT_MEASURED, " / ".join(shares),
                         f"`{s.name}`"])
    if not rows:
        return "## The physical floor\n\nNot measured: `python -m bench floor` writes it."
    return "\n\n".join([
        "## The physical floor",
        "Per env step, XLA's cost analysis of one compiled batched auto-reset step (a loop body counted"
        " once: lower bounds for the MJX envs, whose solver and sub-steps are loops), and the State's"
        " bytes. H100 ceilings in env steps/s: the memory floor (the State read and written once per"
        " step at the measured 3.0 TB/s copy rate), XLA's traffic (its bytes accessed at that rate),"
        " arithmetic (FP32 datasheet rate, a transcendental as 20 FLOPs). `bench/floor.py` says how."
        " The cost analysis is of the CPU backend's program; the GPU's fusions can move fewer bytes, so"
        " a GPU rate above the XLA-traffic figure is possible (it is not a bound there), unlike one"
        " above the memory floor.",
        table(["env", "FLOPs", "transcendentals", "XLA bytes", "state bytes",
               "H100 ceilings: memory floor / XLA traffic / arithmetic", "best measured on the H100",
               "fraction of memory floor / XLA traffic", "from"], rows)])


# ---- the report ---------------------------------------------------------------------------------


def write_report(results: Path, out: Path) -> str:
    """Read `results`, write `out` and its figures (in `figures/` beside it); returns the markdown."""
    sources = load_sources(results)
    items = throughputs(sources)
    figures = out.parent / "figures"
    text = "\n\n".join([section_preface(sources), section_throughput(items, figures), section_training(sources),
                        section_sweep(sources, figures), section_scaling(sources), section_brax(sources),
                        section_floor(sources, items),
                        section_targets(items, sources)]) + "\n"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text, encoding="utf-8")
    return text


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.report", description=__doc__.split("\n\n")[0])
    parser.add_argument("--results", default=str(DEFAULT_RESULTS), help="folder of result JSON files")
    parser.add_argument("--out", default=str(DEFAULT_OUT), help="markdown file to write; figures go beside it")
    args = parser.parse_args(argv)
    write_report(Path(args.results), Path(args.out))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
