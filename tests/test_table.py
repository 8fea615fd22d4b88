"""The results table in README.md and docs/results.md is the one `python -m experiments.table`
generates from the committed runs, and every committed run is of the experiment file it is named
after."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from experiments import table
from jaxrl_robots import config

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "experiments" / "results"
RESULT_DIRS = sorted(p.name for p in RESULTS.iterdir() if p.is_dir())
# A README of a sweep or table output names the command that made it.
COMMAND = re.compile(r"jaxrl-robots sweep |python -m experiments\.\w+|python -m bench\.\w+")


@pytest.mark.parametrize("path", table.TARGETS, ids=lambda p: p.name)
def test_committed_table_is_the_generated_one(path):
    text = path.read_text()
    assert table.MARKERS.search(text), f"{path.name} has no <!-- results:begin --> marker"
    assert table.rewrite(text, table.read_rows()) == text, (
        f"{path.name}'s results table differs from the committed results: run python -m experiments.table"
    )


def test_every_result_toml_gives_a_row():
    rows = table.read_rows()
    assert len(rows) == len(list(RESULTS.glob("*/result.toml")))
    assert all(len(row.cells) == len(table.COLUMNS) for row in rows)


def test_spread_over_seeds_is_mean_and_range():
    assert table._measure_text([0.5], "{:.2f}", "x") == "0.50 x"
    assert table._measure_text([1.0, 1.0], "{:.0f}", "x") == "1 x (every seed)"
    assert table._measure_text([1.0, 2.0, 6.0], "{:.1f}", "x") == "3.0 (1.0 to 6.0) x"


def _results_dir(tmp_path, monkeypatch, data: str, spec: str):
    """A results directory x in tmp_path with s.json = `data` and result.toml = `spec`, which the
    table module reads as its only source root."""
    directory = tmp_path / "results" / "x"
    directory.mkdir(parents=True)
    (directory / "s.json").write_text(data)
    (directory / "result.toml").write_text(spec)
    monkeypatch.setattr(table, "ROOT", tmp_path)
    monkeypatch.setattr(table, "SOURCE_ROOTS", (tmp_path / "results",))
    return directory


def test_efficiency_measures_follow_the_time_and_scale_their_values(tmp_path, monkeypatch):
    directory = _results_dir(
        tmp_path, monkeypatch, '{"wall_s": 12.0, "episodes": 340.0, "env_steps": 65536.0}',
        'system = "s"\npaper = "p"\npaper_figure = "f"\nseeds = [0]\ndevice = "d"\ncommand = "c"\n'
        '[[ours]]\nlabel = "o"\nfile = "s.json"\nkey = ["wall_s"]\n'
        '[time]\nlabel = "to it"\nfile = "s.json"\nkey = ["wall_s"]\n'
        '[[efficiency]]\nlabel = "episodes"\nformat = "{:.0f}"\nfile = "s.json"\nkey = ["episodes"]\n'
        '[[efficiency]]\nlabel = "env steps"\nformat = "{:.0f} k"\nscale = 0.001\nfile = "s.json"\n'
        'key = ["env_steps"]\n')
    row = table.read_row(directory)
    assert row.cells[6] == "12 s to it; 340 episodes; 66 k env steps"


def test_passes_counts_the_seeds_past_a_bound_read_from_a_file_or_given(tmp_path, monkeypatch):
    directory = _results_dir(
        tmp_path, monkeypatch, '{"c": [0.0, 0.05, 0.08, 0.01], "hand": 0.05, "n": [100, 97, 100, 100]}',
        'system = "s"\npaper = "p"\npaper_figure = "f"\nseeds = [0, 1, 2, 3]\ndevice = "d"\ncommand = "c"\n'
        '[[ours]]\nlabel = "per minute"\nformat = "{:.2f}"\nfile = "s.json"\nkey = ["c", "{i}"]\n'
        'passes = {below = {file = "s.json", key = ["hand"]}, what = "below the hand-coded"}\n'
        '[[ours]]\nlabel = "% path"\nformat = "{:.0f}"\nfile = "s.json"\nkey = ["n", "{i}"]\n'
        'passes = {at_least = 100, what = "lap it"}\n'
        '[time]\nlabel = "t"\nfile = "s.json"\nkey = ["hand"]\nonce = true\n')
    row = table.read_row(directory)
    # 0.05 is not below 0.05: strictly below, two of four.
    assert row.cells[3].startswith("0.04 (0.00 to 0.08) per minute, 2 of 4 seeds below the hand-coded; "
                                   "99 (97 to 100) % path, 3 of 4 seeds lap it")
    bad = (directory / "result.toml").read_text().replace("at_least = 100, ", "")
    (directory / "result.toml").write_text(bad)
    with pytest.raises(ValueError, match="x: passes needs one of below, above, at_least, at_most"):
        table.read_row(directory)


def test_a_missing_value_is_named_left_out_of_the_mean_and_never_passes(tmp_path, monkeypatch):
    spec = ('system = "s"\npaper = "p"\npaper_figure = "f"\nseeds = [0, 1, 2, 3]\ndevice = "d"\ncommand = "c"\n'
            '[[ours]]\nlabel = "episodes"\nformat = "{:.0f}"\nfile = "s.json"\nkey = ["e", "{i}"]\n'
            'missing = "never"\npasses = {at_most = 520, what = "within 520"}\n'
            '[time]\nlabel = "t"\nfile = "s.json"\nkey = ["t"]\nonce = true\n'
            '[[efficiency]]\nlabel = "to it"\nformat = "{:.0f}"\nfile = "s.json"\nkey = ["e", "{i}"]\n'
            'missing = "never"\n')
    directory = _results_dir(tmp_path, monkeypatch, '{"e": [132, null, 520, 521], "t": 1.0}', spec)
    assert table.read_row(directory).cells[6] == "1 s t; 391 (132 to 521) to it (seed 1: never)"
    # 520 is at most 520, 521 is not; the null seed is named, not averaged, and does not pass.
    assert table.read_row(directory).cells[3].startswith(
        "391 (132 to 521) episodes (seed 1: never), 2 of 4 seeds within 520")
    (directory / "s.json").write_text('{"e": [{"n": 132}, null, {"n": null}, {"n": 7}], "t": 1.0}')
    (directory / "result.toml").write_text(spec.replace('key = ["e", "{i}"]', 'key = ["e", "{i}", "n"]'))
    assert table.read_row(directory).cells[3].startswith("70 (7 to 132) episodes (seeds 1, 2: never), 2 of 4")
    (directory / "result.toml").write_text(spec)
    (directory / "s.json").write_text('{"e": [null, null, null, null], "t": 1.0}')
    assert table.read_row(directory).cells[3].startswith("never episodes, 0 of 4 seeds within 520")
    (directory / "result.toml").write_text(spec.replace('missing = "never"\n', ""))
    with pytest.raises(TypeError, match="is None, not a number"):  # a null is an error unless named
        table.read_row(directory)


def test_a_marker_with_a_group_takes_only_that_groups_rows():
    rows = [table.Row("a", "g1", 0, ("a",) * 8), table.Row("b", "g2", 1, ("b",) * 8)]
    text = "<!-- results:begin g2 -->\nold\n<!-- results:end -->\n"
    new = table.rewrite(text, rows)
    assert "| b |" in new and "| a |" not in new and "old" not in new


@pytest.mark.parametrize("name", RESULT_DIRS)
def test_committed_config_is_its_experiment_file(name):
    """experiments/results/<name>/config.toml is what experiments/<name>.toml resolves to, so the
    committed policy is a run of the file as it is; a directory without such a file is a sweep or
    table output (no policy of its own) whose README names the command."""
    experiment = ROOT / "experiments" / f"{name}.toml"
    directory = RESULTS / name
    if not (experiment.exists() and (directory / "config.toml").exists()):
        assert not (directory / "policy.npz").exists(), f"{name} holds a policy but has no experiments/{name}.toml"
        readme = directory / "README.md"
        assert readme.exists() and COMMAND.search(readme.read_text()), f"{name}/README.md names no command"
        return
    committed = config.to_dict(config.load(directory / "config.toml"))
    assert committed == config.to_dict(config.load(experiment))
