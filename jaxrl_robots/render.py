"""`jaxrl-robots render`: a video of the greedy policy of a run, sweep member or results directory.

The roll-out is one compiled program: a single env, the greedy policy, `episodes` consecutive
episodes (the next starting where the env's `reset_from` says, so the Panda arm keeps its pose
and gets a new target), and for every frame the painter's `record` of the state written into
buffers on the device. Frames are drawn on the host afterwards (`envs_mjx.scene`) and encoded:
`.mp4` with imageio's ffmpeg plugin (libx264, the writer Gymnasium and MuJoCo Playground use),
`.gif` with Pillow (no ffmpeg needed). Both are the `render` extra: `pip install -e '.[render]'`.

Frames: each episode of L steps gives L + 1 frames (its first state, then one per step), at the
env's control rate. The last frame, with the episode's outcome, is held for `HOLD_S` seconds: in
an mp4 as repeated frames, in a GIF as that frame's longer duration; a GIF also merges a frame
equal to the one before into it (as GIF encoders do), so it may hold fewer, longer frames.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxrl_robots.config import ConfigError

HOLD_S = 1.0
GIF_COLORS = 64  # palette per GIF frame; undithered, so flat areas stay flat and compress
FORMATS = (".mp4", ".gif")
INSTALL_HINT = "pip install -e '.[render]'"


@dataclasses.dataclass(frozen=True)
class Rollout:
    """What the roll-out program returns, on the host. T frames (every leaf (T, ...)):

    records:   the painter's records, per frame
    episode:   (T,) int32, episode index of the frame
    step:      (T,) int32, steps taken in the episode (0: its first state)
    ret:       (T,) float32, return of the episode so far
    last:      (T,) bool, the episode's last frame
    success:   (T,) float32, 1 on the last frame of a successful episode
    truncated: (T,) bool, the last frame of an episode the time limit ended
    """

    records: dict
    episode: np.ndarray
    step: np.ndarray
    ret: np.ndarray
    last: np.ndarray
    success: np.ndarray
    truncated: np.ndarray

    @property
    def num_frames(self) -> int:
        return int(self.episode.shape[0])


def _base(env: Any) -> Any:
    while hasattr(env, "env"):
        env = env.env
    return env


def make_rollout(env: Any, policy: Callable[[Any, jax.Array], jax.Array], record: Callable[[Any], dict],
                 episodes: int, max_steps: int) -> Callable[[Any, jax.Array], tuple[dict, jax.Array]]:
    """Return `rollout(policy_state, key) -> (buffers, num_frames)`, a jittable function.

    `env` is the unwrapped env (no auto-reset: the episode's last state is a frame of its own);
    `policy(policy_state, obs (1, ...)) -> (1, ...)` the greedy policy; `record(state)` a painter's.
    An episode ends when the env terminates or truncates it, or after `max_steps` steps. The
    buffers hold `episodes * (max_steps + 1)` frames, of which the first `num_frames` are filled.
    """
    from envs_mjx.core import reset_from

    capacity = episodes * (max_steps + 1)

    def frame(state, episode, steps, ret, last, success, truncated) -> dict:
        return {"records": record(state), "episode": episode, "step": steps, "ret": ret, "last": last,
                "success": success, "truncated": truncated}

    def rollout(policy_state: Any, key: jax.Array) -> tuple[dict, jax.Array]:
        key_reset, key_run = jax.random.split(key)
        state = env.reset(key_reset)
        zero_i, zero_f, no = jnp.zeros((), jnp.int32), jnp.zeros((), jnp.float32), jnp.zeros((), bool)
        first = frame(state, zero_i, zero_i, zero_f, no, zero_f, no)
        buffers = jax.tree.map(lambda x: jnp.zeros((capacity,) + x.shape, x.dtype).at[0].set(x), first)

        def unfinished(carry):
            t, _, episode, _, _, _, _ = carry
            return (episode < episodes) & (t < capacity)

        def body(carry):
            t, state, episode, steps, ret, ended, buffers = carry
            key_t = jax.random.fold_in(key_run, t)

            def restart(_):
                return reset_from(env, state, key_t), zero_i, zero_f, no, zero_f, no

            def advance(_):
                action = policy(policy_state, state.obs[None])[0]
                nxt = env.step(state, action)
                over = nxt.terminated | nxt.truncated | (steps + 1 >= max_steps)
                cut = over & ~nxt.terminated
                return (nxt, steps + 1, ret + nxt.reward, over, nxt.metrics.get("success", zero_f) * over, cut)

            state, steps, ret, over, success, cut = jax.lax.cond(ended, restart, advance, None)
            episode = episode + ended.astype(jnp.int32)
            row = frame(state, episode, steps, ret, over, success, cut)
            buffers = jax.tree.map(lambda buf, x: buf.at[t].set(x), buffers, row)
            # The frame after an episode's last one starts the next episode, unless that was the last.
            done_all = over & (episode + 1 >= episodes)
            return t + 1, state, episode + done_all.astype(jnp.int32), steps, ret, over & ~done_all, buffers

        start = (jnp.ones((), jnp.int32), state, zero_i, zero_i, zero_f, no, buffers)
        t, *_, buffers = jax.lax.while_loop(unfinished, body, start)
        return buffers, t

    return rollout


def run_rollout(env: Any, policy, policy_state: Any, record, key: jax.Array, episodes: int,
                max_steps: int) -> Rollout:
    """Compile and run `make_rollout`, and bring the filled frames to the host."""
    program = jax.jit(make_rollout(env, policy, record, episodes, max_steps))
    buffers, count = jax.device_get(program(policy_state, key))
    cut = jax.tree.map(lambda x: np.asarray(x)[: int(count)], buffers)
    return Rollout(records=cut["records"], episode=cut["episode"], step=cut["step"], ret=cut["ret"],
                   last=cut["last"], success=cut["success"], truncated=cut["truncated"])


def captions(env_name: str, base_env: Any, rollout: Rollout, fps: float, episodes: int) -> list[str]:
    """The caption of every frame, two lines: the env and episode; time, return, and on an episode's
    last frame its outcome."""
    from envs_mjx.scene import outcome_words

    good, bad = outcome_words(base_env)
    out = []
    for t in range(rollout.num_frames):
        text = (f"{env_name}  episode {rollout.episode[t] + 1}/{episodes}\n"
                f"t {rollout.step[t] / fps:.2f} s  return {rollout.ret[t]:.1f}")
        if rollout.last[t]:
            outcome = good if rollout.success[t] > 0 else ("time limit" if rollout.truncated[t] else bad)
            text += f"  -> {outcome}"
        out.append(text)
    return out


def hold_frames(fps: float) -> int:
    """Repeats of an episode's last frame in an mp4: HOLD_S seconds."""
    return max(1, int(round(HOLD_S * fps)))


def _imageio():
    try:
        import imageio.v2 as imageio
        import imageio_ffmpeg  # noqa: F401 (the mp4 writer's ffmpeg binary)
    except ImportError:
        raise ConfigError(f"writing .mp4 needs imageio and imageio-ffmpeg; {INSTALL_HINT}") from None
    return imageio


def write_video(frames, last: np.ndarray, path: Path, fps: float) -> int:
    """Encode `frames` (an iterable of (H, W, 3) uint8, one per `last` flag) to `path`; returns the
    frames in the file (mp4: holds included; GIF: one per distinct frame)."""
    hold = hold_frames(fps)
    if path.suffix == ".mp4":
        imageio = _imageio()
        written = 0
        with warnings.catch_warnings():
            # JAX warns at any fork; the writer's ffmpeg child process shares none of JAX's threads' state.
            warnings.filterwarnings("ignore", message="os.fork", category=RuntimeWarning)
            with imageio.get_writer(path, fps=fps, codec="libx264", quality=7, macro_block_size=2,
                                    ffmpeg_log_level="error") as writer:
                for image, is_last in zip(frames, last, strict=True):
                    for _ in range(1 + hold if is_last else 1):
                        writer.append_data(image)
                        written += 1
        return written
    try:
        from PIL import Image
    except ImportError:
        raise ConfigError(f"writing .gif needs Pillow; {INSTALL_HINT}") from None
    step_ms = 1000.0 / fps
    pictures, durations, previous = [], [], None
    for image, is_last in zip(frames, last, strict=True):
        duration = step_ms * (1 + (hold if is_last else 0))
        if previous is not None and np.array_equal(image, previous):
            durations[-1] += duration  # as Pillow would merge it; done here so the count returned is the file's
            continue
        previous = image
        pictures.append(Image.fromarray(image).quantize(colors=GIF_COLORS, dither=Image.Dither.NONE))
        durations.append(duration)
    durations = [int(round(d)) for d in durations]
    pictures[0].save(path, save_all=True, append_images=pictures[1:], duration=durations, loop=0, optimize=True,
                     disposal=1)
    return len(pictures)


def check_out(out: str | Path, width: int, height: int) -> Path:
    """The output path, checked: .mp4 or .gif, even frame sizes of at least 32 pixels."""
    path = Path(out)
    if path.suffix.lower() not in FORMATS:
        raise ConfigError(f"--out {str(out)!r}: must end in .mp4 or .gif")
    for name, value in (("--width", width), ("--height", height)):
        if value < 32 or value % 2:
            raise ConfigError(f"{name} = {value}: must be an even number of pixels, at least 32")
    return path


def thin(rollout: Rollout, every: int) -> Rollout:
    """Every `every`-th frame of each episode, and each episode's last frame."""
    keep = np.flatnonzero((rollout.step % every == 0) | rollout.last)
    return Rollout(records=jax.tree.map(lambda x: x[keep], rollout.records), episode=rollout.episode[keep],
                   step=rollout.step[keep], ret=rollout.ret[keep], last=rollout.last[keep],
                   success=rollout.success[keep], truncated=rollout.truncated[keep])


def render_run(run_dir: str | Path, out: str | Path, episodes: int = 1, seed: int | None = None, width: int = 320,
               height: int = 240, max_steps: int | None = None, overrides: tuple[str, ...] = (),
               every: int = 1, view: str = "track") -> dict:
    """Roll the greedy policy of `run_dir` for `episodes` episodes and write the video `out`.

    `overrides` are `--set` texts applied to the run's config before the env is built (e.g.
    `env.params.curve=lemniscate` for a classic curve). `max_steps` caps an episode's steps (default:
    the env's time limit). `every` > 1 draws only every `every`-th step (and each episode's last),
    played at the same real-time speed: smaller, quicker GIFs. `view` is the camera of the MuJoCo-drawn
    envs (`envs_mjx.scene.VIEWS`). Returns what was written: frames, episode returns and outcomes.
    """
    from envs_mjx import scene
    from jaxrl_robots import checkpoint, config, run

    path = check_out(out, width, height)
    if episodes < 1:
        raise ConfigError(f"--episodes = {episodes}: must be >= 1")
    if every < 1:
        raise ConfigError(f"--every = {every}: must be >= 1")
    if path.suffix == ".mp4":
        _imageio()
    unread = [text for text in overrides if text.strip().startswith("env.check_params")]
    if unread:
        raise ConfigError(f"--set {unread[0]!r}: a video rolls out the training env; env.check_params only "
                          "sets the in-run check (use env.params)")
    run_dir = Path(run_dir)
    if not (run_dir / run.CONFIG_FILE).is_file():
        raise ConfigError(f"{str(run_dir)!r} is not a run directory (no {run.CONFIG_FILE}); for a sweep, "
                          "name a member: SWEEP_DIR/members/I")
    cfg = config.load(run_dir / run.CONFIG_FILE, overrides)
    trainer, _ = run.build(cfg)
    params = checkpoint.load(run_dir / run.POLICY_FILE, run.policy_template(trainer))
    agent_state = dataclasses.replace(trainer.agent.init(jax.random.key(0)), **{trainer.agent.policy_field: params})
    base = _base(trainer.env)
    limit = trainer.env.spec.max_steps if max_steps is None else max_steps
    if limit < 1:
        raise ConfigError(f"--max-steps = {limit}: must be >= 1")
    seed = cfg.train.seed + cfg.eval.seed_offset if seed is None else seed
    try:
        painter = scene.make_painter(base, width, height, view)
    except scene.RenderError as err:
        raise ConfigError(str(err)) from None
    try:
        rollout = run_rollout(base, trainer.greedy_policy, agent_state, painter.record, jax.random.key(seed),
                              episodes, limit)
        steps = int(np.sum(rollout.step[rollout.last]))
        frames = rollout.num_frames
        text = captions(cfg.env.name, base, rollout, painter.fps, episodes)
        shown = thin(rollout, every)
        text = [text[i] for i in np.flatnonzero((rollout.step % every == 0) | rollout.last)]
        path.parent.mkdir(parents=True, exist_ok=True)
        fps = painter.fps / every
        written = write_video(painter.frames(shown.records, text), shown.last, path, fps)
    finally:
        painter.close()
    ends = np.flatnonzero(rollout.last)
    return {
        "out": str(path),
        "env": cfg.env.name,
        "seed": seed,
        "episodes": int(len(ends)),
        "steps": steps,
        "frames": frames,  # of the roll-out: each episode's first state and one per step
        "drawn_frames": shown.num_frames,  # with `every`
        "video_frames": written,
        "fps": fps,
        "returns": [float(rollout.ret[i]) for i in ends],
        "successes": [bool(rollout.success[i] > 0) for i in ends],
    }
