"""`bench/device_batch.sh`, the GPU machine's step runner: each step in a folder of its own, packed
with its log after it (the device returns a few files only), cut at its limit, none started past
the deadline."""

from __future__ import annotations

import os
import re
import subprocess
import tarfile
from pathlib import Path

SCRIPT = Path(__file__).resolve().parent.parent / "bench" / "device_batch.sh"


def run_batch(tmp_path: Path, steps: str, deadline_s: int) -> tuple[Path, str]:
    (tmp_path / "steps.txt").write_text(steps, encoding="utf-8")
    out = tmp_path / "out"
    env = {**os.environ, "OUT": str(out), "DEADLINE_S": str(deadline_s)}
    done = subprocess.run(["bash", str(SCRIPT), "steps.txt"], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=60, check=True)
    return out, done.stdout


def members(archive: Path) -> dict[str, bytes]:
    with tarfile.open(archive) as tar:
        return {m.name: tar.extractfile(m).read() for m in tar.getmembers() if m.isfile()}


def test_each_step_comes_back_as_one_archive_of_its_folder_and_log(tmp_path):
    steps = ("# a sweep's layout, three folders down, which the device would not return as files\n"
             "20 sweep mkdir -p $OUT/s/members/0 && echo params > $OUT/s/members/0/policy.npz && echo trained"
             " && echo buffers > $OUT/s/checkpoint.npz && cat\n"  # cat: a step reads no later steps
             "\n"
             "20 second echo $OUT")  # a last line without a newline still runs
    out, stdout = run_batch(tmp_path, steps, deadline_s=100)
    assert sorted(p.name for p in out.iterdir()) == ["batch.log", "gpu.csv", "second.tgz", "sweep.tgz"]
    sweep = members(out / "sweep.tgz")
    assert sweep["sweep/s/members/0/policy.npz"] == b"params\n"
    assert "sweep/s/checkpoint.npz" not in sweep  # the replay buffers stay on the device
    assert sweep["sweep/sweep.log"] == b"trained\n"
    assert members(out / "second.tgz")["second/second.log"].decode().strip() == str(out / "second")
    log = (out / "batch.log").read_text().splitlines()
    assert [re.sub(r" in \d+ s ", " in T s ", line) for line in log] == ["sweep: rc 0 in T s (limit 20)",
                                                                        "second: rc 0 in T s (limit 20)"]
    assert "sweep: rc 0" in stdout and "trained" in stdout


def test_a_step_is_cut_at_its_limit_and_none_starts_past_the_deadline(tmp_path):
    steps = "2 slow sleep 5; echo not reached\n5 late echo never\n"
    out, _ = run_batch(tmp_path, steps, deadline_s=31)  # under 30 s left after the first step
    log = (out / "batch.log").read_text().splitlines()
    slow = re.fullmatch(r"slow: rc 124 in (\d+) s \(limit 2\)", log[0])  # 124: timeout's exit status
    assert slow and int(slow[1]) >= 2
    late = re.fullmatch(r"skip late: (\d+) s left", log[1])
    assert late and int(late[1]) < 30
    assert members(out / "slow.tgz") == {"slow/slow.log": b""}
    assert not (out / "late.tgz").exists()
