"""bench/REPORT.md and its figures, regenerated from the records in bench/results/.

    python -m bench report [--results bench/results] [--out bench/REPORT.md]

Every file there is one record of `bench.record`'s schema (one study on one device class); a file
that does not validate is listed with what is wrong, never fatal. Each `kind` has one table maker;
figures go to `figures/` beside the report (matplotlib, Agg backend). Every table names its file.
"""

from __future__ import annotations

import argparse
import statistics
from collections.abc import Callable, Sequence
from pathlib import Path

import matplotlib

from bench import record as schema

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

DEFAULT_RESULTS = schema.RESULTS_DIR
DEFAULT_OUT = Path(__file__).resolve().parent / "REPORT.md"
THROUGHPUT_FIGURE = "env_throughput.png"
SWEEP_FIGURE = "sweep_efficiency.png"
NOT_MEASURED = "not measured"

# reference name in env_throughput data -> its label here
REFERENCE_LABELS = {"mujoco_c_1_thread": "MuJoCo C mj_step, 1 thread", "mujoco_rollout": "MuJoCo C mujoco.rollout",
                    "numpy_host_cpu": "numpy, host CPU",
                    "numpy_single_env_host_cpu": "numpy one env at a time, host CPU"}

Source = tuple[str, dict]  # (file name, record)


# ---- formatting ---------------------------------------------------------------------------------


def number(value) -> float | None:
    """value as a float if it is a number (not a bool), else None."""
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else None


def rate(x: float | None) -> str:
    """14.1 k, 88.7 M, 1.20 G: three significant figures and a prefix."""
    if x is None:
        return "-"
    for scale, prefix in ((1e9, " G"), (1e6, " M"), (1e3, " k")):
        if abs(float(f"{x:.3g}")) >= scale:  # rounded first: 999 996 is "1 M", not "1e+03 k"
            return f"{x / scale:.3g}{prefix}"
    return f"{x:.3g}"


def ratio_text(x: float) -> str:
    """140, 7.52, 0.0224: whole numbers from 100 up, else three significant figures."""
    return f"{x:.0f}" if abs(x) >= 100 else f"{x:.3g}"


def sig(x: float | None) -> str:
    return "-" if x is None else f"{x:.3g}"


def secs(x: float | None) -> str:
    return "-" if x is None else f"{x:.1f}"


def secs2(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


def table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(str(c) for c in row) + " |" for row in rows])


def median(values: Sequence[float | None]) -> float | None:
    values = [v for v in values if v is not None]
    return statistics.median(values) if values else None


def caption(name: str, rec: dict) -> str:
    """Where a table comes from: file, device, commit, command, and the record's note."""
    text = f"From `{name}`: {rec['device']}, commit `{rec['commit'][:12]}`, `{rec['command']}`."
    return text + (f" {rec['note']}" if rec.get("note") else "")


def save_figure(fig, path: Path) -> None:
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ---- env-only throughput ------------------------------------------------------------------------


def good_records(data: dict) -> list[dict]:
    """Records with a size and a rate, sorted by size."""
    ok = [r for r in data["records"] if number(r.get("num_envs")) and number(r.get("env_steps_per_s"))]
    return sorted(ok, key=lambda r: r["num_envs"])


def reference_label(name: str, ref: dict) -> str:
    extras = [f"{int(ref['threads'])} threads" if number(ref.get("threads")) else "",
              f"N = {int(ref['num_envs'])}" if number(ref.get("num_envs")) else ""]
    return ", ".join([REFERENCE_LABELS.get(name, name)] + [e for e in extras if e])


def once_references(data: dict) -> list[tuple[str, str, float]]:
    """(name, label, env steps/s) of the references timed once in the run."""
    return [(name, reference_label(name, ref), ref["env_steps_per_s"]) for name, ref in data["references"].items()
            if isinstance(ref, dict) and number(ref.get("env_steps_per_s"))]


def size_reference(r: dict, name: str) -> float | None:
    ref = r.get("references", {}).get(name)
    return number(ref.get("env_steps_per_s")) if isinstance(ref, dict) else None


def per_size_names(data: dict) -> list[str]:
    """References timed at each record's N (gymnax), apart from those timed once."""
    return list(dict.fromkeys(name for r in good_records(data) for name in r.get("references", {})
                              if name not in data["references"] and size_reference(r, name)))


def throughput_notes(data: dict) -> list[str]:
    """What gave no number: failed sizes, references not installed or failed."""
    notes = [f"N = {r.get('num_envs', '?')} failed: {str(r['error']).splitlines()[0][:120]}"
             for r in data["records"] if "error" in r]
    for refs in [data["references"], *(r.get("references", {}) for r in data["records"])]:
        for name, ref in refs.items():
            if isinstance(ref, str) or (isinstance(ref, dict) and "error" in ref):
                reason = ref if isinstance(ref, str) else str(ref["error"]).splitlines()[0][:120]
                notes.append(f"{REFERENCE_LABELS.get(name, name)}: {reason}")
    return list(dict.fromkeys(notes))


def throughput_table(name: str, rec: dict) -> str:
    data = rec["data"]
    substeps, once, per_size = data["substeps"], once_references(data), per_size_names(data)
    header = ["N", "env steps/s", "compile s"] + ([f"physics steps/s (x {substeps})"] if substeps else [])
    header += [f"x {label}" for _, label, _ in once]
    for ref in per_size:
        header += [f"{ref} env steps/s (same N)", f"x {ref}"]
    rows = []
    for r in good_records(data):
        row = [f"{int(r['num_envs'])}", rate(r["env_steps_per_s"]), secs(number(r.get("compile_s")))]
        row += [rate(r["env_steps_per_s"] * substeps)] if substeps else []
        row += [ratio_text(r["env_steps_per_s"] / value) for _, _, value in once]
        for ref in per_size:
            value = size_reference(r, ref)
            row += [rate(value), "-" if value is None else ratio_text(r["env_steps_per_s"] / value)]
        rows.append(row)
    refs = "; ".join(f"{label}: {rate(value)} env steps/s" for _, label, value in once) or "none timed once"
    notes = "".join(f" {note}." for note in throughput_notes(data))
    return "\n\n".join([f"### {data['env']}, {rec['device']}", table(header, rows),
                        f"References timed in the same run: {refs}.{notes} {caption(name, rec)}"])


def plot_throughput(sources: Sequence[Source], path: Path) -> None:
    fig, ax = plt.subplots(figsize=(8, 5))
    for i, (_, rec) in enumerate(sources):
        data, colour = rec["data"], f"C{i % 10}"
        records = good_records(data)
        if not records:  # every size failed: its table says so
            continue
        ax.plot([r["num_envs"] for r in records], [r["env_steps_per_s"] for r in records], "o-", color=colour,
                label=f"{data['env']}, {rec['device']}")
        for _, label, value in once_references(data):
            ax.axhline(value, color=colour, linestyle="--", linewidth=0.8, alpha=0.7)
            ax.annotate(label, (records[0]["num_envs"], value), color=colour, fontsize=6, va="bottom")
        for ref in per_size_names(data):  # timed at each N: a dashed curve, not a line
            points = [(r["num_envs"], size_reference(r, ref)) for r in records if size_reference(r, ref)]
            ax.plot(*zip(*points, strict=True), "x--", color=colour, linewidth=0.8, label=f"{ref}, {rec['device']}")
    ax.set(xscale="log", yscale="log", xlabel="N (parallel envs)", ylabel="env steps/s",
           title="Env-only throughput (dashed: references timed in the same run)")
    ax.grid(True, which="major", alpha=0.3)
    ax.legend(fontsize=7)
    save_figure(fig, path)


# ---- training -----------------------------------------------------------------------------------


def time_to_result_table(name: str, rec: dict) -> str:
    data, runs = rec["data"], rec["data"]["runs"]
    success = lambda r: (r.get("eval") or {}).get("success_rate")
    # Runs of `bench.time_to_result --caches` say which compilation cache they had: a column, and a median per cache.
    caches = list(dict.fromkeys(str(r["cache"]) for r in runs if "cache" in r))
    cache_cell = (lambda r: [str(r.get("cache", "-"))]) if caches else (lambda r: [])  # noqa: E731
    rows = [[str(r.get("seed", "-")), *cache_cell(r), secs(number(r.get("command_wall_s"))),
             secs(number(r.get("in_run_time_to_target_s"))), rate(number(r.get("env_steps"))),
             "yes" if r.get("reached") else "no", "-" if number(success(r)) is None else f"{success(r):.2f}",
             "yes" if r.get("cut") else ""] for r in runs]
    for cache in caches or [None]:
        group = [r for r in runs if cache is None or str(r.get("cache")) == cache]
        rows.append(["median", *([cache] if cache else []),
                     secs(median([number(r.get("command_wall_s")) for r in group])),
                     secs(median([number(r.get("in_run_time_to_target_s")) for r in group])),
                     rate(median([number(r.get("env_steps")) for r in group])),
                     f"{sum(bool(r.get('reached')) for r in group)} / {len(group)}", "", ""])
    header = ["seed", *(["compilation cache"] if caches else []), "command wall s", "in-run time to criterion s",
              "env steps", "reached", "held-out success", "cut by a limit"]
    overrides = " ".join(f"`{o}`" for o in data["overrides"]) or "none"
    return "\n\n".join([f"### {rec['study']}, {rec['device']}", table(header, rows),
                        f"Config `{data['config']}`, overrides {overrides}. {caption(name, rec)}"])


def vs_peers_table(name: str, rec: dict) -> str:
    data = rec["data"]
    seeds = [x for x in data["seeds"] if isinstance(x, int)]
    rows = []
    for row in data["table"]:
        mine = {r["seed"]: r for r in data["runs"] if r.get("impl") == row.get("impl")}
        cells = [NOT_MEASURED if seed not in mine else "not reached" if number(mine[seed].get("time_to_500_s")) is None
                 else f"{mine[seed]['time_to_500_s']:.1f} ({rate(number(mine[seed].get('steps_to_500')))})"
                 for seed in seeds]
        ratio = number(row.get("time_ratio_vs_first_ours"))
        rows.append([str(row.get("impl", "?")), *cells, secs(number(row.get("median_time_to_500_s"))),
                     rate(number(row.get("median_steps_to_500"))),
                     f"{row.get('reached', '?')} / {row.get('runs', '?')}", "-" if ratio is None else f"{ratio:.2f}"])
    header = ["implementation", *(f"seed {x}: s (env steps)" for x in seeds), "median s", "median env steps",
              "reached", "time / ours (first row)"]
    return "\n\n".join([f"### CartPole-v1 to a greedy return of 500, {rec['device']}", table(header, rows),
                        caption(name, rec)])


def race_table(name: str, rec: dict) -> str:
    data = rec["data"]
    seeds = [x for x in data["seeds"] if isinstance(x, int)]
    rows = []
    for row in data["table"]:
        mine = {r.get("seed"): r for r in data["runs"]
                if r.get("impl") == row.get("impl") and r.get("cache") == row.get("cache")}
        cells = [NOT_MEASURED if seed not in mine else "not reached" if number(mine[seed].get("time_s")) is None
                 else f"{mine[seed]['time_s']:.1f} ({rate(number(mine[seed].get('steps_to_target')))})"
                 for seed in seeds]
        held = [r.get("held_out") for r in mine.values() if isinstance(r.get("held_out"), dict)]
        held_text = " / ".join(sig(number(h.get("mean_return"))) for h in held) or "-"
        ratio = number(row.get("time_ratio_vs_ours"))
        rows.append([str(row.get("impl", "?")), str(row.get("cache", "?")), *cells,
                     secs(number(row.get("median_time_s"))), secs(number(row.get("median_compile_wall_s"))),
                     rate(number(row.get("median_steps_to_target"))),
                     f"{row.get('reached', '?')} / {row.get('runs', '?')}", held_text,
                     "-" if ratio is None else f"{ratio:.2f}"])
    header = ["implementation", "cache", *(f"seed {x}: s (env steps)" for x in seeds), "median s", "median compile s",
              "median env steps", "reached", "held-out mean return", "time / ours (same cache)"]
    overrides = " ".join(f"`{o}`" for o in data.get("overrides", [])) or "none"
    notes = " ".join(str(n) for n in data.get("notes", []))
    return "\n\n".join([f"### {data['env']} to a greedy return of {data['target_return']:g}, {rec['device']}",
                        table(header, rows),
                        f"Criterion: {data.get('criterion', '-')}. Our config `{data.get('config', '-')}`, overrides "
                        f"{overrides}.{' ' + notes if notes else ''} {caption(name, rec)}"])


def compile_breakdown_table(name: str, rec: dict) -> str:
    data = rec["data"]
    rows = [[str(r.get("program", "?")), secs2(number(r.get("trace_s"))), secs2(number(r.get("lower_s"))),
             secs2(number(r.get("compile_s"))), secs2(number(r.get("first_call_s"))),
             rate(number(r.get("hlo_ops"))), "yes" if r.get("cache_hit") else "no"] for r in data["programs"]]
    total = lambda key: sum(number(r.get(key)) or 0.0 for r in data["programs"])  # noqa: E731
    rows.append(["all", secs2(total("trace_s")), secs2(total("lower_s")), secs2(total("compile_s")),
                 secs2(total("first_call_s")), "", ""])
    overrides = " ".join(f"`{o}`" for o in data["overrides"]) or "none"
    members = f", a sweep of {data['members']} seeds" if data.get("members") else ""
    return "\n\n".join([f"### {data['config']}{members}, {rec['device']}, {data['cache']} cache",
                        table(["program", "trace s", "lower s", "XLA compile s", "first call s", "HLO ops",
                               "from the cache"], rows),
                        f"Overrides {overrides}. {caption(name, rec)}"])


def fig14_table(name: str, rec: dict) -> str:
    rows = [[algo, " / ".join("not reached" if number(x) is None else rate(x) for x in entry.get("steps_to_500", [])),
             secs(number(entry.get("wall_s")))] for algo, entry in rec["data"]["algos"].items()]
    return "\n\n".join([f"### CartPole Fig. 14, fixed budget, seeds vmapped, {rec['device']}",
                        table(["algorithm", "env steps to 500, per seed", "wall s, all seeds (one program)"], rows),
                        caption(name, rec)])


# ---- sweeps, devices, peers, floor --------------------------------------------------------------


def sweep_records(rec: dict) -> list[dict]:
    return sorted((r for r in rec["data"]["records"] if number(r.get("num_members"))), key=lambda r: r["num_members"])


def sweep_table(name: str, rec: dict) -> str:
    rows = [[str(int(r["num_members"])), secs(number(r.get("compile_s"))), sig(number(r.get("best_s"))),
             sig(number(r.get("s_per_member"))), rate(number(r.get("env_steps_per_s"))),
             "-" if number(r.get("efficiency")) is None else f"{r['efficiency']:.2f}"] for r in sweep_records(rec)]
    s = rec["data"]["settings"]
    labels = {"num_envs": "N = {} envs", "env_steps_per_member": "{} env steps", "updates_per_env_step":
              "{} updates per env step", "batch_size": "batch {}", "replay": "{} replay"}
    plain = lambda v: (f"{int(v)}" if float(v).is_integer() else f"{v:.3g}") if number(v) is not None else v
    settings = ", ".join(text.format(plain(s[k])) for k, text in labels.items() if k in s)
    header = ["K", "compile s", "run s", "s per member", "env steps/s, all members", "efficiency K t(1) / t(K)"]
    return "\n\n".join([f"### {rec['data']['config']}, {rec['device']}", table(header, rows),
                        f"Per member: {settings or 'settings not recorded'}. {caption(name, rec)}"])


def plot_sweep(sources: Sequence[Source], path: Path) -> None:
    fig, ax = plt.subplots(figsize=(6, 4))
    largest = 1
    for _, rec in sources:
        points = [(r["num_members"], r["efficiency"]) for r in sweep_records(rec) if number(r.get("efficiency"))]
        if points:
            ax.plot(*zip(*points, strict=True), "o-", label=f"{Path(rec['data']['config']).stem}, {rec['device']}")
            largest = max(largest, points[-1][0])
    ax.plot([1, largest], [1, largest], "k:", linewidth=0.8, label="K members for the price of one")
    ax.set(xscale="log", yscale="log", xlabel="K (members)", ylabel="K t(1) / t(K)", title="Sweep efficiency")
    ax.legend(fontsize=7)
    save_figure(fig, path)


def scaling_row(name: str, rec: dict) -> list[str]:
    """One row: the one-device record against the all-device one (a row says so where one is missing)."""
    data = rec["data"]
    records = sorted((r for r in data["records"] if number(r.get("num_devices"))), key=lambda r: r["num_devices"])
    if len(records) != 2:
        return [data["what"], data["config"], "-", rec["device"], "-", "unfinished: not two records", "-", "-",
                f"`{name}`"]
    one, many = records
    if data["what"] == "sweep":
        what = f"sweep of {data.get('num_members', '?')} members"
        times = f"{secs(number(one.get('run_s')))} / {secs(number(many.get('run_s')))} s run"
        diff = (f"params {sig(number(data.get('max_abs_param_difference')))}, "
                f"metrics {sig(number(data.get('max_abs_metric_difference')))}")
    else:
        what = "one run, envs sharded"
        reach = lambda r: ("not reached" if number(r.get("time_to_stop_success_s")) is None
                           else f"{secs(r['time_to_stop_success_s'])} s")
        rates = [rate(number(r.get("env_steps_per_s"))) for r in (one, many)]
        times = f"{rates[0]} / {rates[1]} env steps/s; to the criterion {reach(one)} / {reach(many)}"
        diff = (f"greedy checks {sig(number(data.get('max_abs_check_difference')))} "
                f"over {data.get('chunks_compared')} chunks")
    speedup = number(data.get("speedup"))
    return [what, data["config"], " ".join(data["overrides"]) or "-", rec["device"], f"1 / {int(many['num_devices'])}",
            times, "-" if speedup is None else f"{speedup:.2f}x", diff, f"`{name}`"]


def brax_row(name: str, rec: dict) -> list[str]:
    e = rec["data"]
    first = e.get("first_eval_at_95")
    first_text = (f"{rate(number(first.get('env_steps')))} steps, {secs(number(first.get('wall_s')))} s"
                  if isinstance(first, dict) else "never")
    flag = number(e["flag_rate"])
    return [e["algo"], e["env"], rec["device"], e["brax"], rate(number(e["env_steps"])), secs(number(e["wall_s"])),
            rate(number(e.get("env_steps_per_s"))), first_text, "-" if flag is None else f"{flag:.2f}",
            "yes" if e.get("headline_met") else "no", f"`{name}`"]


def best_rate(rec: dict | None) -> tuple[float, int] | None:
    """(env steps/s, N) of the fastest size of an env_throughput record."""
    records = good_records(rec["data"]) if rec else []
    best = max(records, key=lambda r: r["env_steps_per_s"], default=None)
    return (best["env_steps_per_s"], int(best["num_envs"])) if best else None


def floor_rows(name: str, rec: dict, by_study: dict) -> list[list[str]]:
    rows = []
    for env, e in rec["data"]["envs"].items():
        ceiling = e.get("h100_ceiling_env_steps_per_s", {})
        gpu = by_study.get((f"env_throughput_{env}", "h100"))
        best = best_rate(gpu[1] if gpu else None)
        shares = [f"{100 * best[0] / v:.2g} %" if best and v else NOT_MEASURED
                  for v in (number(ceiling.get(k)) for k in ("memory_floor", "xla_traffic"))]
        rows.append([env, sig(number(e.get("flops_per_env_step"))), sig(number(e.get("transcendentals_per_env_step"))),
                     sig(number(e.get("xla_bytes_accessed_per_env_step"))), sig(number(e.get("state_bytes_per_env"))),
                     " / ".join(rate(number(ceiling.get(k))) for k in ("memory_floor", "xla_traffic", "arithmetic")),
                     f"{rate(best[0])} (`{gpu[0]}`)" if best else NOT_MEASURED, " / ".join(shares), f"`{name}`"])
    return rows


# ---- targets ------------------------------------------------------------------------------------


def verdict(value: float | None, goal: float, strictly: bool = False) -> str:
    """"met" when value >= goal (> with `strictly`), "not met", or "not measured" when value is None."""
    if value is None:
        return NOT_MEASURED
    return "met" if value > goal or (value == goal and not strictly) else "not met"


def reference_rate(rec: dict | None, name: str) -> float | None:
    ref = rec["data"]["references"].get(name) if rec else None
    return number(ref.get("env_steps_per_s")) if isinstance(ref, dict) else None


def target_rows(by_study: dict) -> list[list[str]]:
    def get(study: str, cls: str) -> tuple[str, dict | None]:
        name, rec = by_study.get((study, cls), ("-", None))
        return (f"`{name}`" if rec else "-"), rec

    where, gpu = get("env_throughput_panda_reach", "h100")
    best = best_rate(gpu)
    rows = [["Panda env-only >= 1e9 env steps/s on the H100",
             f"{rate(best[0])} at N = {best[1]}" if best else NOT_MEASURED, where, verdict(best and best[0], 1e9)]]
    h200_where, h200 = get("env_throughput_panda_reach", "h200")
    if h200 and best_rate(h200):  # context only: the target names the H100
        top = best_rate(h200)
        rows.append(["(context) the same on an H200, not the H100 the target names", f"{rate(top[0])} at N = {top[1]}",
                     h200_where, f"{verdict(top[0], 1e9)} on the H200"])
    cpu_where, cpu = get("env_throughput_panda_reach", "cpu")
    numpy_rate = reference_rate(cpu, "numpy_host_cpu")
    ratio = best_rate(cpu)[0] / numpy_rate if best_rate(cpu) and numpy_rate else None
    measured = f"{ratio_text(ratio)}x" if ratio else NOT_MEASURED
    gpu_numpy = reference_rate(gpu, "numpy_host_cpu")
    if not ratio and best and gpu_numpy:  # context only: a ratio across devices does not decide the target
        measured += f" (the H100 run: JAX on the GPU {ratio_text(best[0] / gpu_numpy)}x numpy on the host CPU)"
    rows.append(["Panda env-only >= 50x numpy on the CPU (JAX and the batched numpy step on the same CPU, same run)",
                 measured, cpu_where, verdict(ratio, 50)])

    where, bal = get("env_throughput_balancer", "h100")
    at = next((r for r in good_records(bal["data"]) if r["num_envs"] == 65536), None) if bal else None
    substeps = bal["data"]["substeps"] if bal else None
    physics = at["env_steps_per_s"] * substeps if at and substeps else None
    rollout = reference_rate(bal, "mujoco_rollout")
    vs_rollout = at["env_steps_per_s"] / rollout if at and rollout else None
    rows += [["Balancer MJX >= 5e6 physics steps/s on the H100 at N = 65536",
              f"{rate(physics)} ({rate(at['env_steps_per_s'])} env steps/s x {substeps})" if physics else NOT_MEASURED,
              where, verdict(physics, 5e6)],
             ["Balancer MJX faster than MuJoCo C `mujoco.rollout` on the GPU host's cores (N = 65536)",
              f"{ratio_text(vs_rollout)}x the rollout ({rate(rollout)} env steps/s)" if vs_rollout else NOT_MEASURED,
              where, verdict(vs_rollout, 1.0, strictly=True)]]

    for label, cls in (("CPU", "cpu"), ("H100", "h100")):
        where, peers = get("cartpole_vs_peers", cls)
        rejax = next((r for r in peers["data"]["table"] if str(r.get("impl", "")).lower().startswith("rejax")),
                     None) if peers else None
        ratio = number(rejax.get("time_ratio_vs_first_ours")) if rejax else None
        ours = peers["data"]["table"][0].get("impl", "ours") if peers else ""
        rows.append([f"CartPole training >= 5x rejax in time to return 500, {label}",
                     f"{ratio:.2f}x (rejax time / {ours} time)" if ratio else NOT_MEASURED, where, verdict(ratio, 5.0)])
    return rows


# ---- the report ---------------------------------------------------------------------------------


PREFACE = (
    "Generated by `python -m bench report` from the records in `bench/results/` (one file per study and "
    "device class, layout in `bench/README.md`); edit those, not this page. Env-only throughput is env steps "
    "per second of one compiled `lax.scan` of random-action, auto-reset steps, the best of 3 timed calls, with "
    "the first call (compile included) apart. Time to result is wall time to a config's stop criterion, compile "
    "included. Every ratio against a peer or a reference (MuJoCo C, numpy, gymnax, rejax, SB3, brax) compares "
    "numbers taken in one run on one machine (on a GPU machine, possibly the GPU against its host's CPU); ratios "
    "across files are not made. The `cpu` device class is a 2-core machine, often shared: treat its wall times "
    "as +-30 %.")

# kind -> (section title, its introduction, table maker of one record)
SECTIONS: dict[str, tuple[str, str, Callable[[str, dict], str]]] = {
    "env_throughput": ("Env-only throughput", "", throughput_table),
    "time_to_result": ("Training: time to result",
                       "Per seed, a fresh `jaxrl-robots train` process (`bench/time_to_result.py`): the process's "
                       "wall time, the runner's time to the stop criterion (compile included), and the held-out "
                       "greedy evaluation of the kept policy. A `full_run_*` study has no stop criterion: its "
                       "wall time is the whole run.", time_to_result_table),
    "cartpole_vs_peers": ("CartPole against peers",
                          "CartPole-v1 time to a greedy return of 500, compile included, ours (fresh processes) "
                          "against rejax and SB3 in the same run (`bench/cartpole_vs_peers.py`); medians over "
                          "seeds.", vs_peers_table),
    "race": ("Races against rejax, cold and warm compilation cache",
             "Wall time from a fresh process's start to a mean greedy return, ours against rejax in the same run "
             "(`bench/race.py`): `cold` with an empty persistent compilation cache, `warm` a second run on the same "
             "cache folder. rejax trains its whole budget in one program, so its time is a pro-rata share of it. "
             "Ours is then judged on held-out episodes.", race_table),
    "compile_breakdown": ("Compile time by program",
                          "Per program a run compiles (`bench/compile_breakdown.py`, an empty compilation cache): "
                          "tracing to a jaxpr, lowering to StableHLO, XLA's compile, and the first call (the first "
                          "chunk's execution for `run_iterations` and `report`).", compile_breakdown_table),
    "cartpole_fig14": ("CartPole Fig. 14", "", fig14_table),
    "sweep_efficiency": ("Sweep efficiency",
                         "Cost of a vmapped sweep of K members (`python -m bench sweep`) against one run with the "
                         "same env steps per member: efficiency K t(1) / t(K) is K when K members cost as much as "
                         "one, 1 when they cost K separate runs. N, updates per env step and batch size decide "
                         "whether vmapping pays: a member that already fills the device leaves little room.",
                         sweep_table),
}


def section(kind: str, sources: Sequence[Source], figures: Path) -> str:
    title, intro, make = SECTIONS[kind]
    parts = [f"## {title}"] + ([intro] if intro else [])
    if not sources:
        return "\n\n".join(parts + [f"{NOT_MEASURED}: no `{kind}` records."])
    figure = {"env_throughput": (plot_throughput, THROUGHPUT_FIGURE), "sweep_efficiency": (plot_sweep, SWEEP_FIGURE)}
    if kind in figure:
        plot, file = figure[kind]
        plot(sources, figures / file)
        parts.append(f"![{title}]({figures.name}/{file})")
    return "\n\n".join(parts + [make(name, rec) for name, rec in sources])


def row_section(title: str, intro: str, header: Sequence[str], rows: list[list[str]], kind: str) -> str:
    return "\n\n".join([f"## {title}", intro, table(header, rows) if rows else f"{NOT_MEASURED}: no `{kind}` records."])


def render(loaded: Sequence[tuple[str, dict | None, list[str]]], figures: Path) -> str:
    """The report's markdown from `bench.record.load`'s list; figures are written into `figures`."""
    good = [(name, rec) for name, rec, _ in loaded if rec is not None]
    by_kind = {kind: [s for s in good if s[1]["kind"] == kind] for kind in schema.KINDS}
    by_study = {(rec["study"], rec["device_class"]): (name, rec) for name, rec in good}
    index = [[f"`{name}`", rec["study"], rec["kind"], rec["device"], f"`{rec['commit'][:12]}`"] for name, rec in good]
    index += [[f"`{name}`", "-", "not read: " + "; ".join(errors), "-", "-"] for name, rec, errors in loaded
              if rec is None]
    parts = ["# Benchmark report", PREFACE, table(["file", "study", "kind", "device", "commit"], index),
             "## Targets",
             "Computed from the records (env-only rates are the best of 3 calls; CartPole ratios are medians over "
             "seeds).",
             table(["target", "measured", "from", "status"], target_rows(by_study)),
             *(section(kind, by_kind[kind], figures) for kind in SECTIONS),
             row_section("Scaling over devices",
                         "`python -m bench scaling sweep|envs` runs one program on the first device, then on all of "
                         "them, in one process: a sweep's member axis laid over the devices, or one run's N envs "
                         "(`train.shard_envs`). The difference column is the largest absolute difference between the "
                         "two (0 is bit-identical). On a CPU the devices are forced host devices sharing its cores: a "
                         "rehearsal of the multi-GPU command (`bench/device_scaling.sh`), not a speed-up to expect.",
                         ["what", "config", "overrides", "device", "devices", "one / all", "speed-up",
                          "largest difference", "from"], [scaling_row(*s) for s in by_kind["scaling"]], "scaling"),
             row_section("brax's trainers on our envs",
                         "brax's own `sac.train` / `ppo.train` on `to_brax(env)` with brax's published settings "
                         "(`python -m bench brax`), judged by our greedy evaluation of the returned policy (100 "
                         "episodes): the balancer's headline is the flag in at least 95 of them. Wall time includes "
                         "compilation and brax's own evaluations; the first brax evaluation at >= 95 % flags is "
                         "brax's, on its 128 episodes.",
                         ["algo", "env", "device", "brax", "env steps", "wall s", "env steps/s",
                          "first brax eval >= 95 %", "our flag rate", "headline", "from"],
                         [brax_row(*s) for s in by_kind["brax_peers"]], "brax_peers"),
             row_section("The physical floor",
                         "Per env step, XLA's cost analysis of one compiled batched auto-reset step (a loop body "
                         "counted once: lower bounds for the MJX envs, whose solver and sub-steps are loops), and the "
                         "State's bytes. H100 ceilings in env steps/s: the memory floor (the State read and written "
                         "once per step at the H100's copy rate), XLA's traffic (its bytes accessed at that rate), "
                         "arithmetic (FP32 datasheet rate, a transcendental as 20 FLOPs); `bench/floor.py` says how. "
                         "The cost analysis is of the CPU backend's program; the GPU's fusions can move fewer bytes, "
                         "so a GPU rate above the XLA-traffic figure is possible (it is not a bound there), unlike one "
                         "above the memory floor.",
                         ["env", "FLOPs", "transcendentals", "XLA bytes", "state bytes",
                          "H100 ceilings: memory floor / XLA traffic / arithmetic", "best measured on the H100",
                          "fraction of memory floor / XLA traffic", "from"],
                         [row for s in by_kind["floor"] for row in floor_rows(*s, by_study)], "floor")]
    return "\n\n".join(parts) + "\n"


def write_report(results: Path, out: Path) -> str:
    """Read `results`, write `out` and its figures (in `figures/` beside it); returns the markdown."""
    text = render(schema.load(results), out.parent / "figures")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text, encoding="utf-8")
    return text


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench report", description=__doc__.split("\n\n")[0])
    parser.add_argument("--results", default=str(DEFAULT_RESULTS), help="folder of result records")
    parser.add_argument("--out", default=str(DEFAULT_OUT), help="markdown file to write; figures go beside it")
    args = parser.parse_args(argv)
    write_report(Path(args.results), Path(args.out))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
