"""The README's gallery: a short GIF and a still frame of each committed trained robot.

    python -m experiments.gallery [--out docs/figures/gallery] [--only NAME ...]

For each entry of `GALLERY` (a committed results directory, the roll-out's settings) this runs
`jaxrl_robots.render.render_run` to NAME.gif and saves its last frame, the episode's outcome, as
NAME.png. Sizes and frame steps are chosen to keep each file under `MAX_BYTES`; the script says
so when one is not. Everything comes from the committed policies, so the gallery regenerates.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
RESULTS = REPO / "experiments" / "results"
DEFAULT_OUT = REPO / "docs" / "figures" / "gallery"
MAX_BYTES = 300_000


@dataclasses.dataclass(frozen=True)
class Entry:
    """One robot of the gallery: where its policy is and how to roll it out."""

    name: str  # file stem
    results: tuple[str, ...]  # results directories to try, in order (the first that exists)
    width: int = 240
    height: int = 180
    episodes: int = 1
    every: int = 1  # draw every k-th step
    max_steps: int | None = None  # cap an episode's steps
    overrides: tuple[str, ...] = ()  # --set texts for the roll-out
    seed: int | None = None
    view: str = "track"  # camera of the MuJoCo-drawn envs


GALLERY = (
    Entry("balancer", ("balancer_ddpg",), width=200, height=150, every=5),
    Entry("spherical_lemniscate", ("spherical_ddpg_keep_best",), width=240, height=180, every=10,
          overrides=("env.params.curve=lemniscate",), view="overview"),
    Entry("panda_reach", ("panda_reach",), width=360, height=220, episodes=3, every=2),
    Entry("explorer", ("explorer_dqn",), width=200, height=220, every=3, max_steps=300),
    Entry("cartpole", ("cartpole_dqn",), width=200, height=120, every=4, max_steps=200),
    Entry("acrobot", ("acrobot_dqn",), width=160, height=160, episodes=1),
)


def results_dir(entry: Entry) -> Path:
    for name in entry.results:
        if (RESULTS / name / "policy.npz").is_file():
            return RESULTS / name
    raise FileNotFoundError(f"{entry.name}: none of {entry.results} under {RESULTS}")


def last_frame_png(gif: Path, png: Path) -> None:
    """The GIF's last frame (the outcome) as a PNG."""
    from PIL import Image

    with Image.open(gif) as picture:
        picture.seek(picture.n_frames - 1)
        picture.convert("RGB").save(png, optimize=True)


def make_entry(entry: Entry, out_dir: Path) -> dict:
    from jaxrl_robots import render

    gif = out_dir / f"{entry.name}.gif"
    summary = render.render_run(results_dir(entry), gif, episodes=entry.episodes, seed=entry.seed,
                                width=entry.width, height=entry.height, max_steps=entry.max_steps,
                                overrides=entry.overrides, every=entry.every, view=entry.view)
    png = out_dir / f"{entry.name}.png"
    last_frame_png(gif, png)
    sizes = {p.name: p.stat().st_size for p in (gif, png)}
    for name, size in sizes.items():
        if size > MAX_BYTES:
            print(f"gallery: note: {name} is {size} bytes, over {MAX_BYTES}", file=sys.stderr)
    return {"name": entry.name, "results": str(results_dir(entry).relative_to(REPO)), "bytes": sizes,
            "successes": summary["successes"], "steps": summary["steps"], "video_frames": summary["video_frames"]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(DEFAULT_OUT), help="folder for the GIFs and PNGs")
    parser.add_argument("--only", action="append", default=[], help="entry names to make (default: all)")
    args = parser.parse_args(argv)
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    names = {e.name for e in GALLERY}
    unknown = set(args.only) - names
    if unknown:
        parser.error(f"unknown entries {sorted(unknown)}; known: {sorted(names)}")
    made = [make_entry(e, out_dir) for e in GALLERY if not args.only or e.name in args.only]
    print(json.dumps(made, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
