"""The one layout of a bench/results/ file, and the writer every bench command shares.

A file holds one study measured on one device class, `<study>_<device_class>.json`:

    schema        SCHEMA (an int; bumped when a field changes meaning)
    study         what was measured, e.g. "time_to_result_balancer_ddpg", "env_throughput_panda_reach"
    kind          the layout of `data`, one of KINDS (which table the report draws)
    device_class  "cpu", "h100", "h200" (`device_class` of the device kind)
    device        `jax.devices()[0].device_kind` of the run
    commit        the git commit of the code that ran ($BENCH_COMMIT, else `git rev-parse HEAD`,
                  "-dirty" appended when tracked files differed from it; "unknown" without git)
    command       the command line that produced it
    versions      {jax, mujoco, ...} of the run, where recorded
    note          what a reader needs to read the numbers (optional)
    data          the study's payload; its required keys per kind are KINDS[kind]

A newer measurement of the same study on the same device class replaces the file: git keeps the
earlier one. bench/README.md describes each kind's `data`.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from collections.abc import Mapping
from pathlib import Path

SCHEMA = 1
RESULTS_DIR = Path(__file__).resolve().parent / "results"
REPO = Path(__file__).resolve().parent.parent

NUMBER = (int, float)
RECORDS = "a list of objects"  # a list whose items are all JSON objects
# kind -> {key its `data` must have: the type of its value}
KINDS: dict[str, dict[str, type | tuple[type, ...] | str]] = {
    "time_to_result": {"config": str, "overrides": list, "runs": RECORDS},
    "env_throughput": {"env": str, "substeps": (int, type(None)), "references": dict, "records": RECORDS},
    "cartpole_vs_peers": {"seeds": list, "table": RECORDS, "runs": RECORDS},
    "cartpole_fig14": {"steps": int, "algos": dict},
    "sweep_efficiency": {"config": str, "settings": dict, "records": RECORDS},
    "scaling": {"what": str, "config": str, "overrides": list, "records": RECORDS},
    "brax_peers": {"algo": str, "env": str, "brax": str, "env_steps": NUMBER, "wall_s": NUMBER,
                   "flag_rate": NUMBER},
    "floor": {"envs": dict},
    "race": {"env": str, "target_return": NUMBER, "seeds": list, "caches": list, "table": RECORDS, "runs": RECORDS},
    "compile_breakdown": {"config": str, "overrides": list, "cache": str, "programs": RECORDS},
}
REQUIRED: dict[str, type | tuple[type, ...]] = {
    "schema": int, "study": str, "kind": str, "device_class": str, "device": str, "commit": str, "command": str,
    "data": dict,
}
OPTIONAL: dict[str, type | tuple[type, ...]] = {"versions": dict, "note": str}
NAME = re.compile(r"^[a-z0-9][a-z0-9_]*$")


def type_name(expected: type | tuple[type, ...]) -> str:
    return " or ".join(t.__name__ for t in (expected if isinstance(expected, tuple) else (expected,)))


def device_class(device_kind: str) -> str:
    """"cpu", "h100" or "h200" for the device kinds the bench runs on, else the kind as a slug."""
    slug = re.sub(r"[^a-z0-9]+", "-", device_kind.lower()).strip("-")
    return next((name for name in ("cpu", "h100", "h200") if name in slug.split("-")), slug)


def code_commit() -> str:
    """$BENCH_COMMIT (for a copy of the tree without git), else HEAD of this checkout, else "unknown"."""
    if os.environ.get("BENCH_COMMIT"):
        return os.environ["BENCH_COMMIT"]
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True, check=True)
        dirty = subprocess.run(["git", "diff", "--quiet", "HEAD", "--"], cwd=REPO, capture_output=True).returncode
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head.stdout.strip() + ("-dirty" if dirty else "")


def file_name(study: str, cls: str) -> str:
    return f"{study}_{cls}.json"


def make_record(study: str, kind: str, data: Mapping, *, device: str, command: str, versions: Mapping | None = None,
                note: str | None = None, commit: str | None = None) -> dict:
    """A record of the schema; raises ValueError if it does not validate."""
    record = {"schema": SCHEMA, "study": study, "kind": kind, "device_class": device_class(device), "device": device,
              "commit": code_commit() if commit is None else commit, "command": command}
    if versions:
        record["versions"] = dict(versions)
    if note:
        record["note"] = note
    record["data"] = dict(data)
    errors = validate(record)
    if errors:
        raise ValueError(f"record of {study}: " + "; ".join(errors))
    return record


def validate(record, name: str | None = None) -> list[str]:
    """What is wrong with `record` (and its file `name`, if given); [] when it follows the schema."""
    if not isinstance(record, dict):
        return ["not a JSON object"]
    errors = [f"{key}: missing" for key in REQUIRED if key not in record]
    for key, value in record.items():
        expected = REQUIRED.get(key, OPTIONAL.get(key))
        if expected is None:
            errors.append(f"{key}: not a field of the schema")
        elif not isinstance(value, expected) or isinstance(value, bool):
            errors.append(f"{key}: {type(value).__name__}, expected {type_name(expected)}")
    if errors:
        return errors
    if record["schema"] != SCHEMA:
        errors.append(f"schema: {record['schema']}, this code reads {SCHEMA}")
    for key in ("study", "device_class"):
        if not NAME.match(record[key]):
            errors.append(f"{key}: {record[key]!r}, expected lower-case letters, digits and _")
    if record["device_class"] != device_class(record["device"]):
        errors.append(f"device_class: {record['device_class']!r}, but device {record['device']!r} is "
                      f"{device_class(record['device'])!r}")
    if record["kind"] not in KINDS:
        errors.append(f"kind: {record['kind']!r}, expected one of {', '.join(KINDS)}")
    else:
        errors += data_errors(record["kind"], record["data"])
    if name is not None and name != file_name(record["study"], record["device_class"]):
        errors.append(f"file name {name}, expected {file_name(record['study'], record['device_class'])}")
    return errors


def data_errors(kind: str, data: dict) -> list[str]:
    """What is wrong with the `data` of a record of `kind`."""
    errors = []
    for key, expected in KINDS[kind].items():
        value = data.get(key)
        if key not in data:
            errors.append(f"data.{key}: missing")
        elif expected == RECORDS:
            if not isinstance(value, list) or not all(isinstance(item, dict) for item in value):
                errors.append(f"data.{key}: expected {RECORDS}")
        elif not isinstance(value, expected) or isinstance(value, bool):
            errors.append(f"data.{key}: {type(value).__name__}, expected {type_name(expected)}")
    return errors


def write_record(record: Mapping, folder: str | Path | None = None) -> Path:
    """Write `record` as `<folder or bench/results>/<study>_<device_class>.json`, replacing the file
    atomically (a run killed while writing leaves the previous one). Returns the path."""
    path = Path(folder if folder is not None else RESULTS_DIR) / file_name(record["study"], record["device_class"])
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(record, indent=1) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    return path


def write(study: str, kind: str, data: Mapping, *, device: str, command: str, folder: str | Path | None = None,
          versions: Mapping | None = None, note: str | None = None) -> Path:
    """`make_record`, then `write_record`: the one call a bench command makes."""
    return write_record(make_record(study, kind, data, device=device, command=command, versions=versions, note=note),
                        folder)


def command_line(prog: str, argv: list[str] | None) -> str:
    """"python -m PROG ARGS" as the command was given (argv None: this process's arguments)."""
    return shlex.join(["python", "-m", prog, *(sys.argv[1:] if argv is None else argv)])


def load(folder: str | Path | None = None) -> list[tuple[str, dict | None, list[str]]]:
    """(file name, record or None, errors) of every *.json in `folder`, sorted by name."""
    out = []
    for path in sorted(Path(folder if folder is not None else RESULTS_DIR).glob("*.json")):
        try:
            record = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as error:
            out.append((path.name, None, [f"unreadable: {error}"]))
            continue
        errors = validate(record, path.name)
        out.append((path.name, None if errors else record, errors))
    return out
