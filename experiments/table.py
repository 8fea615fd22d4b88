"""The results table, generated from the committed runs.

    python -m experiments.table            # rewrite the table in README.md and docs/results.md
    python -m experiments.table --check    # exit 1 if either file differs from what it would write

Every `experiments/results/<name>/result.toml` is one row: the paper row it reproduces, the paper's
figure as text, where in the committed JSON files (`eval.json`, `summary.json`, a sweep's
`tables.json`, a protocol's JSON) the numbers called "ours" and the time to result are, which seeds
they are, the device and the command that reruns the row. Nothing in the table is typed by hand, so
it cannot drift from the committed files.

A result.toml reads:

    system = "Two-wheel balancer, DDPG"      # the row's first cell
    group = "balancer"                       # the docs/results.md section that repeats the row
    order = 30                               # rows sort by it
    paper = "seeds/003"
    paper_figure = "the flag after about 620 episodes, about 30 min on one CPU"
    seeds = [0]                              # the seeds the values below are from
    device = "2-core CPU"
    command = "jaxrl-robots train experiments/balancer_ddpg.toml --eval"

    [[ours]]                                 # one or more measures, joined by "; "
    label = "flag reached, 100 held-out episodes"
    format = "{:.0%}"                        # Python format of one value
    file = "eval.json"                       # relative to the directory; may be ../<other>/... or
                                             # ../../../bench/results/<record>.json
    key = ["success_rate"]                   # a path into the JSON; "{seed}" / "{i}" in a part
                                             # become each seed / its position in `seeds`
    # or, one source per seed:  sources = [{file = "...", key = [...]}, ...]
    # once = true: one value for all the seeds together (a sweep's wall time, a baseline policy)
    # passes = {below = 0.05, what = "below the hand-coded 0.05"}: after the measure, how many
    #   seeds pass, "9 of 10 seeds below the hand-coded 0.05"; `below`, `above` (strictly), `at_least`
    #   or `at_most`, a number or a source {file = "...", key = [...]} (the bound read from a file)
    # missing = "never": what a JSON null at the key means (a seed that never reached the
    #   criterion); such seeds are left out of the mean, named after it, and never pass

    [time]                                   # the same fields as one [[ours]] measure
    label = "to the stop, compile included"
    file = "summary.json"
    key = ["time_to_stop_success_s"]

    [[efficiency]]                           # optional, in the time cell after the time: the
    label = "episodes to the stop"           # sample efficiency (training episodes, env steps)
    file = "summary.json"                    # to the same criterion; the same fields as [[ours]]
    key = ["episodes"]
    scale = 0.001                            # optional, any measure: the value times this

Several seeds show as "mean (min to max)", a value equal in every seed as "value (every seed)",
one seed alone as its value.

Markers: the whole table goes between `<!-- results:begin -->` and `<!-- results:end -->`; a
`<!-- results:begin GROUP -->` marker takes only the rows of that group.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "experiments" / "results"
# Where a row's numbers may come from: the committed runs, and the bench records (a time to result
# measured by `bench.time_to_result`, one file per study and device class).
SOURCE_ROOTS = (RESULTS, ROOT / "bench" / "results")
TARGETS = (ROOT / "README.md", ROOT / "docs" / "results.md")
MARKERS = re.compile(r"(<!-- results:begin(?: (?P<group>[\w-]+))? -->\n)(.*?)(<!-- results:end -->)", re.S)
COLUMNS = ("system", "paper", "paper's figure", "ours", "seeds", "device", "time to result", "command")


@dataclass(frozen=True)
class Row:
    """One reproduced result, every cell already rendered as markdown text."""

    name: str            # the results directory
    group: str
    order: int
    cells: tuple


def _lookup(data, key: list, seed: int, index: int, where: str, missing_ok: bool = False):
    """The value at `key` (a path of dict keys and list indices) in parsed JSON; None for a null
    there where `missing_ok`."""
    value = data
    for part in key:
        part = str(part).format(seed=seed, i=index)
        if value is None and missing_ok:  # a null on the way: the whole record is missing
            return None
        if isinstance(value, list):
            value = value[int(part)]
        elif isinstance(value, dict) and part in value:
            value = value[part]
        else:
            raise KeyError(f"{where}: no key {part!r} on the path {key}")
    if value is None and missing_ok:
        return None
    if not isinstance(value, (int, float)):
        raise TypeError(f"{where}: {key} is {value!r}, not a number")
    return float(value)


def _values(measure: dict, directory: Path, seeds: list) -> list:
    """One value per seed of a measure ([[ours]] or [time]), or one value if it has `once = true`;
    None for a seed whose value is null where the measure names what that means (`missing`)."""
    if measure.get("once", False):
        seeds = seeds[:1]
    if "sources" in measure:
        sources = measure["sources"]
        if len(sources) != len(seeds):
            raise ValueError(f"{directory.name}: {len(sources)} sources for {len(seeds)} seeds")
    else:
        sources = [{"file": measure["file"], "key": measure["key"]}] * len(seeds)
    values = []
    for index, (seed, source) in enumerate(zip(seeds, sources, strict=True)):
        path = (directory / str(source["file"]).format(seed=seed, i=index)).resolve()
        if not any(root.resolve() in path.parents for root in SOURCE_ROOTS):
            raise ValueError(f"{directory.name}: {source['file']} is outside experiments/results and bench/results")
        where = str(path.relative_to(ROOT))
        values.append(_lookup(json.loads(path.read_text()), source["key"], seed, index, where, "missing" in measure))
    return [None if v is None else v * float(measure.get("scale", 1.0)) for v in values]


def _bound(bound, directory: Path) -> float:
    """A `passes` bound: a number, or one value read like a measure's single source."""
    if isinstance(bound, dict):
        return _values({**bound, "once": True}, directory, [0])[0]
    return float(bound)


def _passing_text(values: list, passes: dict, directory: Path) -> str:
    """How many of the seeds' values pass a measure's `passes`: "k of n seeds <what>"."""
    tests = {"below": lambda v, b: v < b, "above": lambda v, b: v > b, "at_least": lambda v, b: v >= b,
             "at_most": lambda v, b: v <= b}
    given = [name for name in tests if name in passes]
    if len(given) != 1:
        raise ValueError(f"{directory.name}: passes needs one of {', '.join(tests)}")
    bound = _bound(passes[given[0]], directory)
    passed = sum(v is not None and tests[given[0]](v, bound) for v in values)
    return f"{passed} of {len(values)} seeds {passes['what']}"


def _measure_text(values: list, fmt: str, label: str) -> str:
    """A measure over seeds as text: the one value, "value label (every seed)", or
    "mean (min to max) label"."""
    if len(values) == 1:
        return f"{fmt.format(values[0])} {label}".strip()
    low, high = fmt.format(min(values)), fmt.format(max(values))
    if low == high:
        return f"{low} {label} (every seed)".strip()
    return f"{fmt.format(sum(values) / len(values))} ({low} to {high}) {label}".strip()


def _seeds_text(seeds: list) -> str:
    """How many seeds and which: "5 (0-4)", "1 (seed 2)"."""
    if len(seeds) == 1:
        return f"1 (seed {seeds[0]})"
    if seeds == list(range(seeds[0], seeds[0] + len(seeds))):
        return f"{len(seeds)} ({seeds[0]}-{seeds[-1]})"
    return f"{len(seeds)} ({', '.join(str(s) for s in seeds)})"


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _measure_cell_text(measure: dict, directory: Path, seeds: list, default_format: str = "{:.3g}") -> str:
    """One measure ([[ours]], [time] or [[efficiency]]) as text: its values over the seeds, the
    seeds it is missing for, and how many pass its `passes`."""
    values = _values(measure, directory, seeds)
    present = [v for v in values if v is not None]
    fmt, label = measure.get("format", default_format), measure["label"]
    text = _measure_text(present, fmt, label) if present else f"{measure.get('missing')} {label}".strip()
    absent = [seed for seed, v in zip(seeds[:len(values)], values, strict=True) if v is None]  # once: one value
    if absent and present:
        text += f" (seed{'s' if len(absent) > 1 else ''} {', '.join(map(str, absent))}: {measure['missing']})"
    if "passes" in measure:
        text += ", " + _passing_text(values, measure["passes"], directory)
    return text


def read_row(directory: Path) -> Row:
    """The row of one results directory, from its result.toml and the files it names."""
    spec = tomllib.loads((directory / "result.toml").read_text())
    seeds = [int(s) for s in spec["seeds"]]
    ours = "; ".join(_measure_cell_text(m, directory, seeds) for m in spec["ours"])
    time_text = "; ".join([_measure_cell_text(spec["time"], directory, seeds, "{:.0f} s")]
                          + [_measure_cell_text(m, directory, seeds) for m in spec.get("efficiency", [])])
    cells = (
        spec["system"],
        spec["paper"],
        spec["paper_figure"],
        f"{ours} (`{directory.relative_to(ROOT)}/`)",
        _seeds_text(seeds),
        spec["device"],
        time_text,
        f"`{spec['command']}`",
    )
    return Row(directory.name, spec.get("group", ""), int(spec.get("order", 0)), tuple(_cell(c) for c in cells))


def read_rows(results: Path = RESULTS) -> list:
    """Every row, sorted by `order`, then by directory name."""
    rows = [read_row(p.parent) for p in results.glob("*/result.toml")]
    return sorted(rows, key=lambda r: (r.order, r.name))


def render(rows: list) -> str:
    """The markdown table of `rows`."""
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(row.cells) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def rewrite(text: str, rows: list) -> str:
    """`text` with every marked table replaced by the table of its rows."""

    def table(match: re.Match) -> str:
        group = match.group("group")
        chosen = [r for r in rows if group is None or r.group == group]
        return match.group(1) + render(chosen) + match.group(4)

    return MARKERS.sub(table, text)


def main(argv: list | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.table", description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if a file differs from what would be written")
    args = parser.parse_args(argv)
    rows = read_rows()
    stale = []
    for path in TARGETS:
        text = path.read_text()
        if not MARKERS.search(text):
            print(f"{path.relative_to(ROOT)}: no <!-- results:begin --> marker", file=sys.stderr)
            return 1
        new = rewrite(text, rows)
        if new != text:
            stale.append(path)
            if not args.check:
                path.write_text(new)
    for path in stale:
        print(f"{path.relative_to(ROOT)}: {'differs from the committed results' if args.check else 'rewritten'}")
    return 1 if args.check and stale else 0


if __name__ == "__main__":
    sys.exit(main())
