"""Pictures of env states: what each robot looks like on a video frame.

A painter is made for one env by `make_painter(env, width, height)` and has

    fps                          frames per second of real time (the env's control rate)
    record(state) -> dict        per-example and jittable: the few arrays of a `State` a frame
                                 needs (joint positions, the target, the room), gathered on device
    frames(records, captions)    host side: records as numpy, every leaf (T, ...), and T caption
                                 strings -> T frames, each (height, width, 3) uint8
    close()                      frees the renderer

MJX envs (balancer, spherical) are drawn by MuJoCo's offscreen renderer on the env's own MJCF,
with qpos / qvel set into an `MjData` and `mj_forward` per frame, a camera that follows the robot,
and the course or target curve added to the scene as extra geoms; a 2-D inset (Pillow) shows the
whole course or curve and where the robot is. The other envs are 2-D drawings with Pillow: the
Panda arm as lines through its joint frames from the forward kinematics (side and top views), the
explorer's room from above, the classic control tasks as in gymnasium. Rendering MuJoCo needs an
OpenGL context: `setup_gl` picks a headless one (EGL, else OSMesa) before MuJoCo renders.

MuJoCo and Pillow are imported where a painter needs them, so the envs themselves never load them.
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import os
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np

from envs_mjx.core import State

HEADLESS_GL = ("egl", "osmesa")
BACKGROUND = (255, 255, 255)
INK = (30, 30, 30)
TARGET = (220, 40, 40)
CURVE = (40, 110, 220)
TRAIL = (240, 150, 30)
# Camera of the MuJoCo-drawn envs: "track" follows the robot; "overview" stays put over the whole
# course or curve (the robot small; a still background, so GIFs compress well).
VIEWS = ("track", "overview")
# How an episode ended, in each env's words, by env class: (success, failure); a time limit is
# "time limit" everywhere.
OUTCOMES = {
    "Balancer": ("reached the flag", "fell or backed off"),
    "BalancerDiscrete": ("reached the flag", "fell or backed off"),
    "Spherical": ("lapped the curve", "lost the curve"),
    "PandaReach": ("reached the target", "left the workspace or timed out"),
    "Explorer": ("a minute without a collision", "collided"),
    "CartPole": ("kept the pole up", "the pole fell or the cart left"),
    "Acrobot": ("swung the tip above the line", "failed"),
    "Pendulum": ("held upright", "not upright at the end"),
}


class RenderError(RuntimeError):
    """No way to draw this env (no OpenGL context, an env without a painter)."""


def setup_gl() -> str:
    """Make MuJoCo's offscreen renderer usable; returns the backend ("egl", "osmesa", or the user's).

    MUJOCO_GL as set by the user is kept. Without it and without a display, EGL is tried, then
    OSMesa: the first that opens a 1x1 context is kept in MUJOCO_GL. MuJoCo reads MUJOCO_GL when
    it is first imported; if it was imported before (a caller that built an env), its context
    module is reloaded to read the new value.
    """
    if os.environ.get("MUJOCO_GL") or os.environ.get("DISPLAY"):
        return os.environ.get("MUJOCO_GL", "glfw")
    errors = []
    for backend in HEADLESS_GL:
        os.environ["MUJOCO_GL"] = backend
        if backend == "osmesa":
            os.environ["PYOPENGL_PLATFORM"] = "osmesa"
        try:
            import mujoco  # noqa: F401

            gl_context = importlib.import_module("mujoco.rendering.classic.gl_context")
            if getattr(gl_context, "_MUJOCO_GL", None) != backend:
                gl_context = importlib.reload(gl_context)
            context = gl_context.GLContext(1, 1)
            context.make_current()
            context.free()
            return backend
        except Exception as err:  # noqa: BLE001 (any failure means: try the next backend)
            errors.append(f"{backend}: {' '.join(str(err).split())}")  # one line
    del os.environ["MUJOCO_GL"]
    raise RenderError("no headless OpenGL for MuJoCo (" + "; ".join(errors) + "); install Mesa's EGL or OSMesa, "
                      "or set MUJOCO_GL")


def _pil():
    try:
        from PIL import Image, ImageDraw, ImageFont
    except ImportError:
        raise RenderError("rendering needs Pillow; pip install -e '.[render]'") from None
    return Image, ImageDraw, ImageFont


def _font(size: int):
    _, _, font = _pil()
    try:
        return font.load_default(size=size)
    except TypeError:  # Pillow < 10.1 has one fixed size
        return font.load_default()


def caption_image(image: np.ndarray, text: str, corner: str = "top") -> np.ndarray:
    """`image` (H, W, 3) uint8 with `text` (lines split at newlines) on a light band at its top."""
    image_cls, draw_cls, _ = _pil()
    picture = image_cls.fromarray(image)
    draw = draw_cls.Draw(picture, "RGBA")
    size = max(9, picture.height // 22)
    font = _font(size)
    lines = text.split("\n")
    band = (size + 3) * len(lines) + 4
    top = 0 if corner == "top" else picture.height - band
    draw.rectangle((0, top, picture.width, top + band), fill=(255, 255, 255, 190))
    for i, line in enumerate(lines):
        draw.text((4, top + 2 + i * (size + 3)), line, fill=INK, font=font)
    return np.asarray(picture)


class _Canvas:
    """A Pillow drawing in metres: world (x, y) -> pixels, y up, over a box with a margin."""

    def __init__(self, width: int, height: int, x_range: tuple[float, float], y_range: tuple[float, float],
                 origin: tuple[int, int] = (0, 0), size: tuple[int, int] | None = None, image=None):
        image_cls, draw_cls, _ = _pil()
        self.image = image if image is not None else image_cls.new("RGB", (width, height), BACKGROUND)
        self.draw = draw_cls.Draw(self.image, "RGBA")
        w, h = size if size is not None else (width, height)
        span_x, span_y = x_range[1] - x_range[0], y_range[1] - y_range[0]
        self.scale = min((w - 8) / span_x, (h - 8) / span_y)  # pixels per metre, equal on both axes
        self.cx = origin[0] + w / 2 - self.scale * (x_range[0] + x_range[1]) / 2
        self.cy = origin[1] + h / 2 + self.scale * (y_range[0] + y_range[1]) / 2

    def px(self, x: float, y: float) -> tuple[float, float]:
        return self.cx + self.scale * x, self.cy - self.scale * y

    def line(self, points: Sequence[Sequence[float]], fill, width: int = 1) -> None:
        if len(points) >= 2:
            self.draw.line([self.px(*p[:2]) for p in points], fill=fill, width=max(1, width), joint="curve")

    def circle(self, x: float, y: float, radius_m: float, fill=None, outline=None, width: int = 1,
               min_px: float = 1.5) -> None:
        r = max(min_px, self.scale * radius_m)
        u, v = self.px(x, y)
        self.draw.ellipse((u - r, v - r, u + r, v + r), fill=fill, outline=outline, width=width)

    def rect(self, x0: float, y0: float, x1: float, y1: float, fill=None, outline=None, width: int = 1) -> None:
        (u0, v0), (u1, v1) = self.px(x0, y1), self.px(x1, y0)
        self.draw.rectangle((u0, v0, max(u0, u1), max(v0, v1)), fill=fill, outline=outline, width=width)

    def array(self) -> np.ndarray:
        return np.asarray(self.image)


def _base(env: Any) -> Any:
    """The env under any wrappers (`.env` chains, `AutoReset`)."""
    while hasattr(env, "env"):
        env = env.env
    return env


# ---- MuJoCo-rendered envs -------------------------------------------------------------------


def scene_model(xml_path, checker_geoms: tuple[str, ...] = ()):
    """The env's MJCF compiled for pictures: a sky gradient, and a checker floor on `checker_geoms`
    so that motion over it shows. Only its kinematics are used (qpos set, `mj_forward`), so the
    simulation settings of the env's `load_model` do not matter here."""
    import mujoco

    spec = mujoco.MjSpec.from_file(str(xml_path))
    spec.add_texture(name="render_sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
                     builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT, rgb1=[0.75, 0.85, 0.95], rgb2=[1, 1, 1],
                     width=64, height=64)
    if checker_geoms:
        spec.add_texture(name="render_checker", type=mujoco.mjtTexture.mjTEXTURE_2D,
                         builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER, rgb1=[0.85, 0.85, 0.85],
                         rgb2=[0.72, 0.72, 0.72], width=64, height=64)
        material = spec.add_material(name="render_checker", texrepeat=[8, 8])
        material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "render_checker"
        for geom in spec.geoms:
            if geom.name in checker_geoms:
                geom.material = "render_checker"
                geom.rgba = [1, 1, 1, 1]
    model = spec.compile()
    # The MJCF lights are placed for the physics scenes' defaults; a brighter headlight keeps the
    # terrain's top faces from going dark as the camera travels away from them.
    model.vis.headlight.ambient[:] = 0.45
    model.vis.headlight.diffuse[:] = 0.6
    return model


class _MujocoPainter:
    """Shared part of the MJX painters: a renderer on the env's C model, one `MjData` for frames."""

    fps: float

    def __init__(self, xml_path, width: int, height: int, checker_geoms: tuple[str, ...] = (), view: str = "track"):
        import mujoco

        if view not in VIEWS:
            raise RenderError(f"--view {view!r}: must be one of {', '.join(VIEWS)}")
        self.view = view

        self.mujoco = mujoco
        self.model = scene_model(xml_path, checker_geoms)
        self.model.vis.global_.offwidth = max(width, self.model.vis.global_.offwidth)
        self.model.vis.global_.offheight = max(height, self.model.vis.global_.offheight)
        self.width, self.height = width, height
        self.data = mujoco.MjData(self.model)
        try:
            self.renderer = mujoco.Renderer(self.model, height, width, max_geom=4000)
        except Exception as err:  # noqa: BLE001 (the GL backend's own error types vary)
            raise RenderError(f"MuJoCo cannot render (MUJOCO_GL={os.environ.get('MUJOCO_GL')!r}): "
                              f"{' '.join(str(err).split())}") from None
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE

    def pose(self, qpos: np.ndarray, qvel: np.ndarray) -> None:
        self.data.qpos[:] = qpos
        self.data.qvel[:] = qvel
        self.mujoco.mj_forward(self.model, self.data)

    def add_geom(self, kind, size, pos, rgba, mat=None) -> None:
        scene = self.renderer.scene
        if scene.ngeom >= scene.maxgeom:
            return
        mat = np.eye(3).reshape(-1) if mat is None else np.asarray(mat, np.float64).reshape(-1)
        self.mujoco.mjv_initGeom(scene.geoms[scene.ngeom], kind, np.asarray(size, np.float64),
                                 np.asarray(pos, np.float64), mat, np.asarray(rgba, np.float32))
        scene.ngeom += 1

    def add_segment(self, start, end, radius: float, rgba) -> None:
        scene = self.renderer.scene
        if scene.ngeom >= scene.maxgeom:
            return
        geom = scene.geoms[scene.ngeom]
        self.mujoco.mjv_initGeom(geom, self.mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3),
                                 np.eye(3).reshape(-1), np.asarray(rgba, np.float32))
        self.mujoco.mjv_connector(geom, self.mujoco.mjtGeom.mjGEOM_CAPSULE, radius,
                                  np.asarray(start, np.float64), np.asarray(end, np.float64))
        scene.ngeom += 1

    def close(self) -> None:
        self.renderer.close()


class BalancerPainter(_MujocoPainter):
    """The balancer from the side, following the axle; the flag at `flag_distance_m`; an inset of
    the whole course profile with the robot's place on it."""

    def __init__(self, env, width: int, height: int, view: str = "track"):
        from envs_mjx import balancer

        self.balancer = balancer
        self.config = env.config
        super().__init__(balancer.ASSET_PATH, width, height,
                         checker_geoms=("flat_start", "slope_down", "flat_low", "slope_up", "plateau"), view=view)
        self.fps = 1.0 / (env.config.timestep_s * env.config.substeps)
        self.course = balancer.course_vertices()
        self.flag_x = balancer.flag_x_m(env.config.flag_distance_m)
        self.flag_z = float(np.interp(self.flag_x, self.course[:, 0], self.course[:, 1]))
        self.camera.distance = 3.0
        self.camera.azimuth = 90.0  # looking along +y: the course's x runs left to right
        self.camera.elevation = -8.0

    def record(self, state: State) -> dict:
        return {"qpos": state.physics.qpos, "qvel": state.physics.qvel, "distance_m": state.obs[4]}

    def _decorate(self) -> None:
        top = self.flag_z + 1.0
        self.add_segment((self.flag_x, 0.0, self.flag_z), (self.flag_x, 0.0, top), 0.012, (0.2, 0.2, 0.2, 1))
        self.add_geom(self.mujoco.mjtGeom.mjGEOM_BOX, (0.12, 0.005, 0.08), (self.flag_x + 0.12, 0.0, top - 0.08),
                      (0.9, 0.1, 0.1, 1))

    def _inset(self, image: np.ndarray, x_m: float) -> np.ndarray:
        w, h = self.width // 3, self.height // 6
        xs, zs = self.course[:, 0], self.course[:, 1]
        canvas = _Canvas(self.width, self.height, (xs[0], xs[-1]), (zs.min() - 0.1, zs.max() + 0.3),
                         origin=(self.width - w - 4, self.height - h - 4), size=(w, h),
                         image=_pil()[0].fromarray(image))
        canvas.draw.rectangle((self.width - w - 4, self.height - h - 4, self.width - 4, self.height - 4),
                              fill=(255, 255, 255, 170))
        canvas.line(self.course, INK, 2)
        canvas.line([(self.flag_x, self.flag_z), (self.flag_x, self.flag_z + 0.3)], TARGET, 2)
        canvas.circle(x_m, float(np.interp(x_m, xs, zs)) + 0.1, 0.1, fill=TARGET, min_px=3)
        return canvas.array()

    def frames(self, records: dict, captions: Sequence[str]) -> Iterator[np.ndarray]:
        root_x = self.balancer.ROOT_X
        for t, caption in enumerate(captions):
            self.pose(records["qpos"][t], records["qvel"][t])
            if self.view == "track":
                # Aimed above the body, so the flag (1 m over the course) fits under the caption.
                self.camera.lookat[:] = (self.data.qpos[root_x], 0.0, self.data.qpos[self.balancer.ROOT_Z] + 0.55)
            else:
                self.camera.lookat[:] = (float(np.mean(self.course[[0, -1], 0])), 0.0, 0.0)
                self.camera.distance = 8.0
            self.renderer.update_scene(self.data, self.camera)
            self._decorate()
            image = self.renderer.render()
            image = self._inset(image, float(records["qpos"][t][root_x]))
            yield caption_image(image, f"{caption}\ndistance {records['distance_m'][t]:5.2f} m of "
                                       f"{self.config.flag_distance_m:g} m")


class SphericalPainter(_MujocoPainter):
    """The spherical robot from above and behind, following the shell; the desired curve as a line
    of capsules on the floor, the shell's trail; an inset of the whole curve from above."""

    TRAIL_POINTS = 150  # trail capsules drawn in the scene at most (the latest); the inset has all

    def __init__(self, env, width: int, height: int, view: str = "track"):
        from envs_mjx import spherical

        self.spherical = spherical
        super().__init__(spherical.ASSET_PATH, width, height, checker_geoms=("floor",) if view == "track" else (),
                         view=view)
        self.fps = 1.0 / (env.config.timestep_s * env.config.substeps)
        self.camera.distance = 1.6
        self.camera.elevation = -35.0
        self.camera.azimuth = 90.0

    def record(self, state: State) -> dict:
        return {"qpos": state.physics.qpos, "qvel": state.physics.qvel, "curve": state.info.curve,
                "steps": state.info.steps, "path_pct": state.metrics["path_pct"]}

    def _inset(self, image: np.ndarray, curve: np.ndarray, trail: np.ndarray) -> np.ndarray:
        side = min(self.width, self.height) // 3
        lo, hi = curve.min(axis=0) - 0.2, curve.max(axis=0) + 0.2
        origin = (self.width - side - 4, self.height - side - 4)
        canvas = _Canvas(self.width, self.height, (lo[0], hi[0]), (lo[1], hi[1]), origin=origin, size=(side, side),
                         image=_pil()[0].fromarray(image))
        canvas.draw.rectangle((origin[0], origin[1], origin[0] + side, origin[1] + side), fill=(255, 255, 255, 170))
        canvas.line(np.concatenate([curve, curve[:1]]), CURVE, 2)
        canvas.line(trail, TRAIL, 2)
        canvas.circle(*trail[-1], self.spherical.SHELL_RADIUS_M, fill=TARGET, min_px=3)
        return canvas.array()

    def frames(self, records: dict, captions: Sequence[str]) -> Iterator[np.ndarray]:
        trail: list[np.ndarray] = []
        floor = 0.002
        for t, caption in enumerate(captions):
            if records["steps"][t] == 0:
                trail = []
            curve = np.asarray(records["curve"][t], np.float64)
            self.pose(records["qpos"][t], records["qvel"][t])
            shell = self.data.xpos[self.spherical.SHELL].copy()
            trail.append(shell[:2].copy())
            if self.view == "track":
                self.camera.lookat[:] = shell
            else:  # from above, the whole curve in view
                lo, hi = curve.min(axis=0), curve.max(axis=0)
                self.camera.lookat[:] = (*(0.5 * (lo + hi)), 0.0)
                self.camera.elevation = -70.0
                self.camera.distance = 1.3 * float(np.max(hi - lo)) + 0.5
            self.renderer.update_scene(self.data, self.camera)
            # From afar the lines are drawn thicker, and the whole trail (thinned) instead of its end.
            thick = 1.0 if self.view == "track" else 3.0
            closed = np.concatenate([curve, curve[:1]])
            for a, b in zip(closed[:-1], closed[1:], strict=True):
                self.add_segment((*a, floor), (*b, floor), 0.008 * thick, (0.15, 0.4, 0.9, 1))
            path = np.asarray(trail)
            if self.view == "track":
                path = path[-self.TRAIL_POINTS:]
            else:
                path = np.concatenate([path[:: max(1, len(path) // self.TRAIL_POINTS)], path[-1:]])
            for a, b in zip(path[:-1], path[1:], strict=True):
                # Above the curve's capsules, so the trail shows where it runs on the curve.
                z = floor + 0.009 * thick
                self.add_segment((*a, z), (*b, z), 0.005 * thick, (0.95, 0.6, 0.1, 1))
            image = self.renderer.render()
            if self.view == "track":  # the overview shows all the inset would
                image = self._inset(image, curve, np.asarray(trail))
            yield caption_image(image, f"{caption}\npath {records['path_pct'][t]:5.1f} % of the curve")


# ---- 2-D drawings ---------------------------------------------------------------------------


@dataclasses.dataclass
class PandaPainter:
    """The Panda arm as lines through its joint frames (forward kinematics), side view (x, z) and
    top view (x, y) side by side; the target and its tolerance sphere; earlier targets faint."""

    env: Any
    width: int
    height: int
    fps: float = 25.0

    def record(self, state: State) -> dict:
        from envs_mjx import panda

        _, points, flange = panda.joint_axes(state.physics)
        return {"points": points, "flange": flange, "target": state.info.target}

    def frames(self, records: dict, captions: Sequence[str]) -> Iterator[np.ndarray]:
        tolerance = self.env.config.tolerance_m
        reach = 1.0
        half = self.width // 2
        done_targets: list[np.ndarray] = []
        for t, caption in enumerate(captions):
            if t > 0 and not np.array_equal(records["target"][t], records["target"][t - 1]):
                done_targets.append(records["target"][t - 1])
            chain = np.concatenate([np.zeros((1, 3)), records["points"][t], records["flange"][t][None]])
            views = ((0, 2, "side (x, z)", (-reach, reach), (-0.3, 1.3)), (0, 1, "top (x, y)", (-reach, reach),
                                                                          (-reach, reach)))
            image = None
            for k, (i, j, label, xr, yr) in enumerate(views):
                top = self.height // 5  # below the caption
                canvas = _Canvas(self.width, self.height, xr, yr, origin=(k * half, top),
                                 size=(half, self.height - top), image=image)
                image = canvas.image
                if i == 0 and j == 2:
                    canvas.line([(-reach, 0.0), (reach, 0.0)], (160, 160, 160), 1)
                for old in done_targets[-8:]:
                    canvas.circle(old[i], old[j], tolerance, fill=(240, 190, 190))
                canvas.line(chain[:, [i, j]], INK, max(2, self.width // 90))
                for p in chain[1:-1]:
                    canvas.circle(p[i], p[j], 0.02, fill=CURVE, min_px=2)
                canvas.circle(chain[-1][i], chain[-1][j], 0.015, fill=TRAIL, min_px=2)
                target = records["target"][t]  # over the arm: the reached target stays in view
                canvas.circle(target[i], target[j], tolerance, outline=TARGET, width=2, min_px=3)
                canvas.draw.text((k * half + 4, self.height - 14), label, fill=(120, 120, 120), font=_font(10))
            yield caption_image(np.asarray(image), caption)

    def close(self) -> None:
        pass


@dataclasses.dataclass
class ExplorerPainter:
    """ExplorerBot's room from above: walls, boxes, the robot's disc and heading, its four ToF rays
    (to the reading, red where something is within range), and its trail this episode."""

    env: Any
    width: int
    height: int

    @property
    def fps(self) -> float:
        return self.env.config.control_hz

    def record(self, state: State) -> dict:
        return {"pose": state.info.pose, "boxes": state.info.boxes, "tof": state.info.history[0, 2:],
                "collisions": state.info.collisions, "steps": state.info.steps}

    def frames(self, records: dict, captions: Sequence[str]) -> Iterator[np.ndarray]:
        c = self.env.config
        half = c.half_size_m
        angles = np.deg2rad(np.asarray(c.sensor_angles_deg))
        trail: list[np.ndarray] = []
        for t, caption in enumerate(captions):
            if records["steps"][t] == 0:
                trail = []
            pose = records["pose"][t]
            trail.append(pose[:2])
            canvas = _Canvas(self.width, self.height, (-half, half), (-half, half + 0.5))  # room for the caption
            canvas.rect(-half, -half, half, half, outline=INK, width=3)
            for box in records["boxes"][t]:
                if box[2] > box[0]:
                    canvas.rect(*box, fill=(150, 150, 150))
            canvas.line(trail, TRAIL, 2)
            bearing = pose[2] + angles
            directions = np.stack([np.cos(bearing), np.sin(bearing)], -1)
            origins = pose[None, :2] + c.robot_radius_m * directions
            for origin, direction, reading in zip(origins, directions, records["tof"][t], strict=True):
                end = origin + reading * c.sensor_range_m * direction
                canvas.line([origin, end], TARGET if reading < 1.0 else CURVE, 2)
            canvas.circle(pose[0], pose[1], c.robot_radius_m, fill=(60, 60, 60))
            nose = pose[:2] + c.robot_radius_m * np.asarray([np.cos(pose[2]), np.sin(pose[2])])
            canvas.line([pose[:2], nose], (255, 255, 255), 2)
            yield caption_image(canvas.array(), f"{caption}\ncollisions {int(records['collisions'][t])}")

    def close(self) -> None:
        pass


@dataclasses.dataclass
class ClassicPainter:
    """Cart-pole, acrobot and pendulum drawn as gymnasium draws them: the physics state of `State`."""

    env: Any
    width: int
    height: int
    fps: float = 50.0

    def record(self, state: State) -> dict:
        return {"physics": state.physics}

    def frames(self, records: dict, captions: Sequence[str]) -> Iterator[np.ndarray]:
        kind = type(self.env).__name__
        for t, caption in enumerate(captions):
            s = np.asarray(records["physics"][t], np.float64)
            if kind == "CartPole":
                limit = self.env.config.x_threshold_m
                canvas = _Canvas(self.width, self.height, (-limit - 0.3, limit + 0.3), (-0.6, 1.4))
                canvas.line([(-limit, 0.0), (limit, 0.0)], INK, 1)
                canvas.rect(s[0] - 0.25, -0.12, s[0] + 0.25, 0.12, fill=(60, 60, 60))
                tip = (s[0] + math.sin(s[2]), math.cos(s[2]))
                canvas.line([(s[0], 0.0), tip], TRAIL, 6)
            elif kind == "Acrobot":
                canvas = _Canvas(self.width, self.height, (-2.2, 2.2), (-2.2, 2.2))
                canvas.line([(-2.2, 1.0), (2.2, 1.0)], (160, 160, 160), 1)  # the height to swing above
                elbow = (math.sin(s[0]), -math.cos(s[0]))
                tip = (elbow[0] + math.sin(s[0] + s[1]), elbow[1] - math.cos(s[0] + s[1]))
                canvas.line([(0.0, 0.0), elbow, tip], CURVE, 6)
                canvas.circle(0.0, 0.0, 0.05, fill=INK)
            else:  # Pendulum: th = 0 upright
                canvas = _Canvas(self.width, self.height, (-1.3, 1.3), (-1.3, 1.3))
                canvas.line([(0.0, 0.0), (math.sin(s[0]), math.cos(s[0]))], TARGET, 8)
                canvas.circle(0.0, 0.0, 0.05, fill=INK)
            yield caption_image(canvas.array(), caption)

    def close(self) -> None:
        pass


def outcome_words(env: Any) -> tuple[str, str]:
    """(success, failure) words of an episode's end for `env` (wrappers looked through)."""
    return OUTCOMES.get(type(_base(env)).__name__, ("success", "failed"))


def make_painter(env: Any, width: int, height: int, view: str = "track"):
    """The painter of `env` (wrappers looked through) for frames of width x height pixels; `view`
    (`VIEWS`) picks the camera of the MuJoCo-drawn envs, the 2-D drawings show everything anyway."""
    base = _base(env)
    name = type(base).__name__
    if view not in VIEWS:
        raise RenderError(f"--view {view!r}: must be one of {', '.join(VIEWS)}")
    if name in ("Balancer", "BalancerDiscrete"):
        setup_gl()
        return BalancerPainter(base, width, height, view)
    if name == "Spherical":
        setup_gl()
        return SphericalPainter(base, width, height, view)
    if name == "PandaReach":
        return PandaPainter(base, width, height)
    if name == "Explorer":
        return ExplorerPainter(base, width, height)
    if name in ("CartPole", "Acrobot", "Pendulum"):
        painter = ClassicPainter(base, width, height)
        painter.fps = 1.0 / (getattr(base.config, "dt_s", None) or base.config.tau_s)
        return painter
    raise RenderError(f"env {name!r} has no drawing; render knows balancer, spherical, panda_reach, explorer, "
                      "cartpole, acrobot and pendulum")
