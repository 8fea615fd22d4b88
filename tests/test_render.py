"""`jaxrl-robots render` on the committed trained policies: a video file with the frames the
roll-out had, frames that change as the robot moves, and the outcome the policy reached.

Kept cheap: small frames and episodes cut short with --max-steps (the roll-out still is the
whole compiled program, with its episode loop and resets)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from jaxrl_robots import render

from helpers import assert_one_line_error, call

REPO = Path(__file__).resolve().parent.parent
RESULTS = REPO / "experiments" / "results"
WIDTH, HEIGHT = 96, 72

# imageio's ffmpeg reader starts a process; JAX warns at every fork.
pytestmark = pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")
imageio = pytest.importorskip("imageio.v2", reason="the render extra: pip install -e '.[render]'")
Image = pytest.importorskip("PIL.Image")


def results_dir(*names: str) -> Path:
    """The first committed results directory of `names` that exists (one may be renamed)."""
    for name in names:
        if (RESULTS / name / "policy.npz").is_file():
            return RESULTS / name
    raise AssertionError(f"none of {names} under {RESULTS}")


def read_mp4(path: Path) -> np.ndarray:
    with imageio.get_reader(path) as reader:
        return np.stack(list(reader.iter_data()))


def read_gif(path: Path) -> tuple[np.ndarray, list[int]]:
    with Image.open(path) as gif:
        frames, durations = [], []
        for i in range(gif.n_frames):
            gif.seek(i)
            frames.append(np.asarray(gif.convert("RGB")))
            durations.append(gif.info["duration"])
    return np.stack(frames), durations


def band_rows(height: int) -> int:
    """Rows of the caption band at the top of a frame (three lines, `scene.caption_image`)."""
    size = max(9, height // 22)
    return 3 * (size + 3) + 4


def picture_change(frames: np.ndarray) -> float:
    """Mean absolute change, 0-255, between the first and the last frame of the picture below the
    caption and left of the insets (the robot and the scene, not the text)."""
    rows = band_rows(frames.shape[1])
    part = frames[:, rows:, : 2 * frames.shape[2] // 3].astype(np.float64)
    return float(np.mean(np.abs(part[-1] - part[0])))


def render_cli(tmp_path: Path, run_dir: Path, out_name: str, *extra: str) -> dict:
    out = tmp_path / out_name
    result = call("render", str(run_dir), "--out", str(out), "--width", str(WIDTH), "--height", str(HEIGHT),
                  *extra)
    assert result.rc == 0, result.stderr
    # MJX's import prints that it found no warp on stdout: the summary is the JSON object after that.
    summary = json.loads(result.stdout[result.stdout.index("{"):])
    assert out.is_file() and out.stat().st_size > 0
    return summary


@pytest.mark.parametrize("names, episodes, max_steps", [
    (("balancer_ddpg",), 1, 15),
    (("explorer_dqn",), 2, 12),
], ids=["balancer", "explorer"])
def test_render_mp4_has_the_rollouts_frames_and_the_robot_moves(tmp_path, names, episodes, max_steps):
    summary = render_cli(tmp_path, results_dir(*names), "video.mp4", "--episodes", str(episodes),
                         "--max-steps", str(max_steps))
    frames = read_mp4(Path(summary["out"]))
    assert frames.shape[1:] == (HEIGHT, WIDTH, 3)
    assert summary["episodes"] == episodes
    assert summary["steps"] <= episodes * max_steps
    # Each episode: its first state and one frame per step; the last frame held HOLD_S seconds.
    assert summary["frames"] == summary["steps"] + episodes
    assert summary["drawn_frames"] == summary["frames"]
    assert len(frames) == summary["video_frames"] == summary["frames"] + episodes * render.hold_frames(summary["fps"])
    assert picture_change(frames) > 1.0, "the picture below the caption did not change"


def test_render_panda_gif_several_targets_in_a_row(tmp_path):
    run_dir = results_dir("panda_reach")
    summary = render_cli(tmp_path, run_dir, "panda.gif", "--episodes", "3", "--seed", "7")
    frames, durations = read_gif(Path(summary["out"]))
    assert summary["episodes"] == 3
    # The committed policy reaches its target well within the 200-step limit (eval.json: 100/100).
    assert summary["successes"] == [True, True, True], summary
    # A GIF keeps a frame per step unless it equals the one before (then that one lasts longer),
    # and holds each episode's last frame as a longer duration.
    assert summary["frames"] == summary["steps"] + 3
    assert summary["frames"] // 2 < len(frames) == summary["video_frames"] <= summary["frames"]
    hold = render.hold_frames(summary["fps"])
    step_ms = 1000.0 / summary["fps"]
    assert sum(durations) == pytest.approx((summary["frames"] + 3 * hold) * step_ms, abs=len(frames))
    assert picture_change(frames) > 1.0
    # The third target is elsewhere than the first: the red of the target ring moved.
    red = (frames[..., 0] > 180) & (frames[..., 1] < 90) & (frames[..., 2] < 90)
    assert red[0].any() and red[-1].any()
    assert not np.array_equal(red[0], red[-1])


def test_render_spherical_on_a_set_curve_every_other_step(tmp_path):
    """--set applies to the roll-out's config (a classic curve for the spherical robot); --every 2
    draws steps 0, 2, ..., 10 of the 11 frames, at half the frame rate."""
    summary = render_cli(tmp_path, RESULTS / "spherical_ddpg_keep_best", "lemniscate.mp4", "--max-steps", "10",
                         "--set", "env.params.curve=lemniscate", "--every", "2")
    assert summary["frames"] == 11 and summary["drawn_frames"] == 6
    assert summary["fps"] == pytest.approx(10.0)
    frames = read_mp4(Path(summary["out"]))
    assert len(frames) == summary["video_frames"] == 6 + render.hold_frames(10.0)
    assert picture_change(frames) > 1.0


def test_render_refuses_bad_output_and_missing_extra(tmp_path, monkeypatch):
    run_dir = RESULTS / "cartpole_dqn"
    assert_one_line_error(call("render", str(run_dir), "--out", str(tmp_path / "x.avi")), ".mp4 or .gif")
    assert_one_line_error(call("render", str(run_dir), "--out", str(tmp_path / "x.gif"), "--width", "33"),
                          "--width", "even")
    assert_one_line_error(call("render", str(tmp_path), "--out", str(tmp_path / "x.gif")), "not a run directory")
    assert_one_line_error(call("render", str(run_dir), "--out", str(tmp_path / "x.gif"), "--set",
                               "env.check_params.max_steps=5"), "env.check_params only sets the in-run check")
    assert not (tmp_path / "x.gif").exists()
    monkeypatch.setitem(sys.modules, "imageio", None)  # as if the render extra were not installed
    monkeypatch.setitem(sys.modules, "imageio.v2", None)
    assert_one_line_error(call("render", str(run_dir), "--out", str(tmp_path / "x.mp4")),
                          "pip install -e '.[render]'")
    assert not (tmp_path / "x.mp4").exists()
