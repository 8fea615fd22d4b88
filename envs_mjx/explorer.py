"""ExplorerBot: a two-wheeled differential-drive robot with four time-of-flight (ToF) range sensors
in a walled square room with box obstacles, in pure JAX.

Source: `seeds/004` ("Towards Robot Navigation with Deep Reinforcement Learning"), sections
"ExplorerBot", "Deep Q-Learning" (the state tuple), "Learning to Navigate with the Camera" and
"Learning to Navigate with the ToFs" (reward functions, action spaces, Fig. 3), Figs. 4 and 6 (the
evaluation: one minute from each of five start locations, average reward per step). The paper ran a
real robot and has no simulator; everything geometric below is our choice (docs/envs.md).

Frames and units: room frame, origin at the room's centre, x right, y up, metres; heading theta in
rad, counter-clockwise from +x, wrapped to [-pi, pi). "Left" is counter-clockwise of the heading.

Robot ("ExplorerBot": "forward and backwards at up to 1m/s ... turn by driving the wheels at
different speeds"): a disc of radius `robot_radius_m` = 0.075 m (a desk robot 15 cm across; the
paper's carries a Raspberry Pi 3 and a 3S LiPo) on two wheels `wheel_base_m` = 0.12 m apart.
Motor speeds m = (m_left, m_right) in [-1, 1] are fractions of `max_wheel_speed_m_s` = 1 m/s, set
directly (continuous-rotation servos: no acceleration limit). Wheel speeds v_l = m_left v_max,
v_r = m_right v_max; forward speed v = (v_l + v_r) / 2, turn rate omega = (v_r - v_l) / wheel_base
(positive: left). Each physics sub-step of `physics_dt_s` = 0.02 s integrates this exactly (an arc
of radius v / omega, a straight line at omega = 0); a control step holds the motor speeds for
1 / (control_hz physics_dt_s) sub-steps, so the control rate (paper: 2 Hz camera, 10 Hz ToF, 50 Hz
the hand-coded policy) changes nothing of the physics.

Room: a square of `room_size_m` = 2 m with walls on all four sides (the paper: the robot "takes
longer than 4 seconds to reach a wall from the middle of our test environment", which is 1 m at
the quarter speed of action space 3). `num_obstacles` = 4 axis-aligned boxes, each side uniform in
[`obstacle_min_m`, `obstacle_max_m`] = [0.1, 0.4] m, centre uniform so the box lies inside the
room; boxes may touch walls and overlap each other. They are drawn anew at every reset from the
reset key, never within `start_clearance_m` = 0.1 m of the robot's start disc: each box takes the
first of `obstacle_candidates` = 16 draws that keeps clear; if none does (rare), the box is empty,
a point at the room corner (-L/2, -L/2), which the disc can never reach.

Pocket rooms (ours, not the paper's; default off): with probability `pocket_prob` a `reset` (not
`reset_at`: the protocol's rooms do not depend on it) starts the robot inside a dead-end alcove,
the geometry of the wedged minutes of trained policies (docs/results.md, "ExplorerBot"): a box
parallel to one wall of a random corner, its near side a channel width w uniform in
[`pocket_min_m`, `pocket_max_m`] = [0.2, 0.45] m from that wall, its end a gap uniform in
[0, 2 robot_radius_m) from the corner's other wall, which the disc cannot pass; its length along
the wall uniform in the longer half of the box sides, [(`obstacle_min_m` + `obstacle_max_m`) / 2,
`obstacle_max_m`] = [0.25, 0.4] m, its thickness uniform in [`obstacle_min_m`, `obstacle_max_m`].
It replaces the first box; the other boxes are drawn as above, clear of the start. The start disc
is centred across the channel (w / 2 from the wall), along it uniform between `pocket_margin_m` =
0.01 m clear of the closed end and the box's open end, with a uniform heading.
A share `pocket_bay_share` of the pocket resets (default 0) starts in a bay instead: two boxes
standing out from a random wall, a gap w uniform in [`pocket_min_m`, `pocket_max_m`] apart along
it (the geometry of a trained policy's remaining wedged protocol minute, start 3 room 1: the
bottom wall between boxes 0.42 m apart), each box a gap uniform in [0, 2 robot_radius_m) from the
wall, which the disc cannot pass, its depth into the room uniform in [0.25, 0.4] m and its width
along the wall in [`obstacle_min_m`, `obstacle_max_m`], the bay's centre uniform along the wall
where both fit. They replace the first two boxes. The start disc is centred across the bay, its
distance from the wall uniform between `pocket_margin_m` clear of the wall and the nearer of the
boxes' far sides, at most `obstacle_max_m` from the wall, with a uniform heading (`bay_boxes`).

Sensors ("an array of four time-of-flight (ToF) distance sensors on the front of the chassis,
splayed out slightly such that the outer two sensors can detect objects diagonally in front of
robot ... a range of about about 20cm"): four rays at bearings `sensor_angles_deg` =
(+45, +15, -15, -45) deg from the heading, tof^(1) the leftmost, each starting on the robot's rim
at its own bearing and pointing radially outward; range `sensor_range_m` = 0.2 m. A reading is
d / range clipped to [0, 1], d the exact distance along the ray to the nearest wall or box (slab
intersection, every ray against every box at once): 1 is nothing within range, 0 an obstacle
touching the sensor. Optional faults: Gaussian noise of std `sensor_noise_std` (in reading units,
clipped back to [0, 1]); a "dusty sensor" (the paper: "the leftmost ToF sensor would occasionally
drop to zero distance ... there was dust partially obscuring the sensor"): with probability
`dusty_episode_prob` an episode has one dusty sensor, uniform among the four and drawn at reset,
which reads 0 with probability `dusty_step_prob` at each step (1: always); both default off.

Collisions: after each physics sub-step, a disc overlapping a wall or a box (closer than its
radius, strictly) undoes that sub-step's translation: the robot's centre stays put and its wheels
slip. The sub-step's change of heading is kept, because a disc turning on the spot never overlaps
anything (no contact force on a disc has a torque about its centre); undoing it too left a robot
pivoting on one wheel (action spaces 2 and 3) pinned to a wall until it backed off, which the
hand-coded policy never does (its ToF reward per step in action space 2 at 10 Hz, 64 rooms x
2 min, fell from 0.75 to -0.52). The motor speeds stay as commanded (the servos keep turning, as
the paper's robot "continue[d] to spin the wheels forward" against a wall), so they still enter
the observation and the reward. A collision is counted when a sub-step is blocked while the robot
is not already in contact; contact ends once the disc is more than `contact_release_m` = 0.03 m
clear of everything (more than one sub-step's travel at full speed, 0.02 m, so the gap an undone
move leaves does not end it). Pressing on, or wiggling against, the same wall is one collision;
backing off 3 cm and hitting it again is two. A collision does not end the episode: the paper's
robot drove on after crashes, and its reward already pays for being close to obstacles.

State (the ToF experiment, s_t = (mot_t, tof_t)) and observation:

    frame, (6,) float32:        [0] mot_left  [1] mot_right, in [-1, 1], fraction of full speed
                                [2:6] tof^(1..4), in [0, 1], left to right (bearings +45, +15, -15, -45 deg)
    Observation, (6 h,) float32: the last h = `history` frames, newest first ([0:6] now, [6:12] one
                                step ago, ...; the paper's phi, h = 1 and later h = 4); at reset all
                                h are the first frame

Actions (`action_space`; the paper's Fig. 3 and sections "Learning to Navigate with the Camera"
and "... with the ToFs"):

    0, Box (2,) float32:  ours, not the paper's: (m_left, m_right) set directly, clipped to [-1, 1]
                          (the hand-coded policy's output)
    1, Discrete(9):       a = 3 i + j changes m_left by (i - 1) `speed_delta` and m_right by
                          (j - 1) `speed_delta` (+-10 % of full speed, "dm_i" in Fig. 3), clipped to
                          [-1, 1]: 0 (-,-) 1 (-,0) 2 (-,+) 3 (0,-) 4 (0,0) 5 (0,+) 6 (+,-) 7 (+,0) 8 (+,+)
    2, Discrete(4):       presets (m_left, m_right): 0 forward (1, 1), 1 backward at half speed
                          (-0.5, -0.5) (Fig. 3: "driving backwards (action 1), was half the speed of
                          driving forward (action 0)"), 2 turn left (0, 1), 3 turn right (1, 0)
                          (turning by "driving one wheel forward", as Fig. 3 contrasts with space 3)
    3, Discrete(4):       0 forward at quarter speed (0.25, 0.25), 1 backward at full speed (-1, -1),
                          2 turn left (-1, 0), 3 turn right (0, -1) ("turning was achieved by backing
                          up one of the wheels at full speed"): a random policy drifts backwards

Discrete actions outside the table are clipped into it. Motor speeds start at 0.

Reward, of the frame after the step (tof_{t+1} as measured, noise and dust included, as the robot
measured it; mot_{t+1} as commanded), `reward` selects:

    "sum" (section "Learning to Navigate with the ToFs", the default), alpha default 0.9:
        r_t = alpha (2 min(tof_{t+1}) - 1) + (1 - alpha) { M       if M > 0
                                                          { 2 M     otherwise,   M = mot^(1)_{t+1} + mot^(2)_{t+1}
    "product" (section "Learning to Navigate with the Camera", alpha = 0.75 there):
        R = alpha (2 min(tof_{t+1}) - 1) + (1 - alpha) { mot^(1) mot^(2)    if mot^(1) > 0 or mot^(2) > 0
                                                       { -mot^(1) mot^(2)   otherwise

Optionally, `collision_penalty` p > 0 subtracts p for every collision that starts during the step
(a departure from the paper, whose rewards see obstacles only through the ToF term; default 0, the
paper's reward). It shapes training only: the evaluation protocol scores every policy on the
paper's reward (`experiments/explorer_protocol.py`).

The equations are unnumbered; the extracted text prints the sum form's "mot" as "cot". The
product form is read as printed, with "or" (a logical or): driving forward pays, spinning in place
(one wheel each way, product < 0) and backing up (both < 0, product negated) cost. With "and" the
spin would pay, which the paper's remark that spinning sacrificed "the reward it would have earned
from driving forward" argues against. Sum form range: [-alpha - 4 (1 - alpha), alpha + 2 (1 - alpha)].

Episode: `episode_s` = 60 s (the paper's one-minute trials), `max_steps` = episode_s control_hz
steps, then truncated; never terminated. `metrics["success"]` is 1 on the truncating step of an
episode without a collision (a collision-free minute), else 0; `metrics["collisions"]` is the
episode's collision count so far (so an evaluation's final value is collisions per episode).
`reset_at(key, pose, boxes)` starts from a given pose (and, optionally, a given room) for the
paper's fixed start locations (`START_POSES`, the five of our evaluation protocol,
`experiments/explorer_protocol.py`); the obstacles are then drawn from the key around that pose.
`demonstration_policy()` is the teacher of imitation pre-training: the hand-coded policy.
Everything carried between steps is in `State.info` (`ExplorerInfo`); `State.physics` is empty.
The baselines (random, hand-coded) are in `envs_mjx/explorer_policies.py`.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from envs_mjx.core import (
    Array,
    Box,
    Discrete,
    EnvSpec,
    Key,
    Range,
    State,
    pytree_dataclass,
    setting_ranges,
    start_state,
)

NUM_SENSORS = 4
FRAME_SIZE = 2 + NUM_SENSORS  # motor speeds, then ToF readings
# Presets (m_left, m_right) of the paper's second and third action spaces (Fig. 3), by action index.
PRESETS = {
    2: ((1.0, 1.0), (-0.5, -0.5), (0.0, 1.0), (1.0, 0.0)),
    3: ((0.25, 0.25), (-1.0, -1.0), (-1.0, 0.0), (0.0, -1.0)),
}
NUM_ACTIONS = {1: 9, 2: 4, 3: 4}
# The evaluation protocol's five fixed start poses (x m, y m, heading rad), for `reset_at`: the
# paper placed the robot "in each of five different starting locations" (Figs. 4 and 6) without
# saying where. Ours: the room's centre facing +x (1 m from the wall ahead), and one per quadrant,
# 0.6 m from the centre along each axis (0.4 m from two walls), heading along the nearer walls in
# a pinwheel (north, west, south, east), so no start faces an obstacle it was placed beside.
START_POSES = (
    (0.0, 0.0, 0.0),
    (-0.6, -0.6, 0.5 * math.pi),
    (0.6, -0.6, math.pi),
    (0.6, 0.6, -0.5 * math.pi),
    (-0.6, 0.6, 0.0),
)
REWARDS = ("sum", "product")
# Rays nearly parallel to an axis get this as their direction component, so the slab test never
# divides by zero: the slab's t then lies beyond any room, with the right sign.
_TINY = 1e-9


@dataclasses.dataclass(frozen=True)
class ExplorerConfig:
    """Static settings of ExplorerBot (changing one recompiles); see the module docstring."""

    # Not a field: the range of each numeric setting, for envs_mjx.core.check_settings.
    RANGES = setting_ranges(positive="room_size_m obstacle_min_m obstacle_max_m obstacle_candidates robot_radius_m "
                                     "wheel_base_m max_wheel_speed_m_s sensor_range_m speed_delta history control_hz "
                                     "physics_dt_s episode_s pocket_min_m pocket_max_m",
                            non_negative="num_obstacles start_clearance_m sensor_noise_std contact_release_m "
                                         "collision_penalty pocket_margin_m",
                            unit="dusty_episode_prob dusty_step_prob alpha pocket_prob pocket_bay_share",
                            action_space=Range(0, 3))

    room_size_m: float = 2.0  # side of the square walled room, m
    num_obstacles: int = 4  # axis-aligned boxes per episode
    obstacle_min_m: float = 0.1  # smallest box side, m
    obstacle_max_m: float = 0.4  # largest box side, m
    start_clearance_m: float = 0.1  # free gap between the start disc and every box and wall, m
    obstacle_candidates: int = 16  # draws per box, the first that keeps clear of the start is used
    robot_radius_m: float = 0.075  # the robot's disc, m
    wheel_base_m: float = 0.12  # distance between the wheels, m
    max_wheel_speed_m_s: float = 1.0  # wheel rim speed at motor speed 1, m/s
    sensor_angles_deg: tuple[float, ...] = (45.0, 15.0, -15.0, -45.0)  # ToF bearings from the heading, left first
    sensor_range_m: float = 0.2  # ToF range, m; reading 1 beyond it
    sensor_noise_std: float = 0.0  # Gaussian reading noise, std in reading units (range = 1)
    dusty_episode_prob: float = 0.0  # chance an episode has one dusty sensor (drawn at reset)
    dusty_step_prob: float = 1.0  # chance per step the dusty sensor reads 0
    contact_release_m: float = 0.03  # contact (one collision) ends once this clear of everything, m
    action_space: int = 3  # 0 continuous motor speeds, 1 nine deltas, 2 and 3 the paper's presets (Fig. 3)
    speed_delta: float = 0.1  # motor speed change of action space 1, fraction of full speed
    history: int = 4  # frames stacked in the observation, newest first (paper: 1, then 4)
    reward: str = "sum"  # "sum" (ToF experiment) or "product" (camera experiment)
    alpha: float = 0.9  # weight of the ToF term in the reward (paper: 0.75 and 0.9)
    control_hz: float = 10.0  # actions per second (paper: 2 and 10; hand-coded 50)
    physics_dt_s: float = 0.02  # kinematics sub-step, s; 1 / (control_hz physics_dt_s) must be whole
    episode_s: float = 60.0  # time limit, s (truncated)
    collision_penalty: float = 0.0  # subtracted per collision started in a step; 0 = the paper's reward
    pocket_prob: float = 0.0  # chance a reset starts in a dead-end alcove by a wall (reset_at: never); 0 = off
    pocket_min_m: float = 0.2  # narrowest alcove, wall to box, m
    pocket_max_m: float = 0.45  # widest alcove, m
    pocket_margin_m: float = 0.01  # least gap between the start disc and the alcove's closed end, m
    pocket_bay_share: float = 0.0  # of the pocket resets, the share in a bay between two boxes at a wall

    def __post_init__(self):
        def check(ok: bool, field: str, allowed: str):
            if not ok:
                raise ValueError(f"explorer.{field} = {getattr(self, field)!r}: must be {allowed}")

        check(self.action_space in (0, 1, 2, 3), "action_space", "0, 1, 2 or 3")
        check(self.reward in REWARDS, "reward", "'sum' or 'product'")
        check(0.0 <= self.alpha <= 1.0, "alpha", "in [0, 1]")
        check(self.collision_penalty >= 0.0, "collision_penalty", "at least 0")
        check(self.history >= 1, "history", "at least 1")
        check(len(self.sensor_angles_deg) == NUM_SENSORS, "sensor_angles_deg", f"{NUM_SENSORS} bearings")
        check(self.num_obstacles >= 0, "num_obstacles", "at least 0")
        check(self.obstacle_candidates >= 1, "obstacle_candidates", "at least 1")
        check(0.0 < self.obstacle_min_m <= self.obstacle_max_m < self.room_size_m, "obstacle_min_m",
              "positive, at most obstacle_max_m, which is below room_size_m")
        check(self.robot_radius_m > 0.0 and 2 * (self.robot_radius_m + self.start_clearance_m) < self.room_size_m,
              "robot_radius_m", "positive, the start disc and its clearance fitting in the room")
        check(self.wheel_base_m > 0.0, "wheel_base_m", "positive")
        check(self.sensor_range_m > 0.0, "sensor_range_m", "positive")
        check(self.sensor_noise_std >= 0.0, "sensor_noise_std", "at least 0")
        check(0.0 <= self.dusty_episode_prob <= 1.0, "dusty_episode_prob", "in [0, 1]")
        check(0.0 <= self.dusty_step_prob <= 1.0, "dusty_step_prob", "in [0, 1]")
        check(self.contact_release_m > self.max_wheel_speed_m_s * self.physics_dt_s, "contact_release_m",
              "more than one sub-step's travel at full speed, max_wheel_speed_m_s * physics_dt_s")
        check(self.control_hz > 0 and self.physics_dt_s > 0, "control_hz", "positive, as physics_dt_s")
        ratio = 1.0 / (self.control_hz * self.physics_dt_s)
        check(ratio >= 1.0 - 1e-9 and abs(ratio - round(ratio)) < 1e-6, "control_hz",
              f"such that 1 / (control_hz * physics_dt_s) is a whole number of sub-steps (is {ratio:.4g})")
        check(self.episode_s * self.control_hz >= 1.0, "episode_s", "at least one control step long")
        check(0.0 <= self.pocket_prob <= 1.0, "pocket_prob", "in [0, 1]")
        check(2 * self.robot_radius_m < self.pocket_min_m <= self.pocket_max_m
              and self.pocket_max_m + self.obstacle_max_m < self.room_size_m, "pocket_min_m",
              "above the robot's diameter, at most pocket_max_m, which with obstacle_max_m fits in the room")
        check(0.0 <= self.pocket_bay_share <= 1.0 and (self.pocket_bay_share == 0.0 or self.num_obstacles >= 2),
              "pocket_bay_share", "in [0, 1], and 0 unless num_obstacles >= 2 (a bay takes two boxes)")
        check(0.0 <= self.pocket_margin_m <= self.obstacle_min_m - self.robot_radius_m, "pocket_margin_m",
              "at least 0 and at most obstacle_min_m - robot_radius_m (a start disc beside the shortest box)")

    @property
    def substeps(self) -> int:
        """Physics sub-steps per control step."""
        return int(round(1.0 / (self.control_hz * self.physics_dt_s)))

    @property
    def max_steps(self) -> int:
        """Control steps per episode (the time limit)."""
        return int(round(self.episode_s * self.control_hz))

    @property
    def half_size_m(self) -> float:
        return self.room_size_m / 2.0


@pytree_dataclass
class ExplorerInfo:
    pose: Array  # (3,) float32: x, y (m, room frame), heading (rad, ccw from +x, in [-pi, pi))
    motors: Array  # (2,) float32: left, right motor speed in [-1, 1], as commanded
    boxes: Array  # (K, 4) float32: obstacles x_min, y_min, x_max, y_max, m
    history: Array  # (h, 6) float32: the last h frames, newest first
    collisions: Array  # () int32, collisions this episode
    in_contact: Array  # () bool, touching (blocked, not yet released) at the last sub-step
    dusty_sensor: Array  # () int32, index of this episode's dusty sensor, -1 for none
    steps: Array  # () int32, control steps taken in this episode


def wrap_angle(angle_rad: Array) -> Array:
    """Angles into [-pi, pi); elementwise."""
    return jnp.mod(angle_rad + math.pi, 2 * math.pi) - math.pi


def integrate(pose: Array, motors: Array, dt_s: float, max_speed_m_s: float, wheel_base_m: float) -> Array:
    """Exact differential-drive motion over dt_s at constant motor speeds. Per-example.

    pose: (3,) x, y m, heading rad; motors: (2,) left, right in [-1, 1]. Returns the (3,) pose after
    an arc of turn omega dt: the chord, length v dt sinc(omega dt / 2), at heading + omega dt / 2.
    """
    v_left, v_right = motors[0] * max_speed_m_s, motors[1] * max_speed_m_s
    speed = 0.5 * (v_left + v_right)
    turn = (v_right - v_left) / wheel_base_m * dt_s
    # jnp.sinc(x) is sin(pi x) / (pi x), smooth and 1 at x = 0, so straight lines need no branch.
    chord = speed * dt_s * jnp.sinc(turn / (2 * math.pi))
    mid = pose[2] + 0.5 * turn
    return jnp.stack([pose[0] + chord * jnp.cos(mid), pose[1] + chord * jnp.sin(mid), wrap_angle(pose[2] + turn)])


def clearance(position: Array, boxes: Array, half_size_m: float, radius_m: float) -> Array:
    """Gap from a disc's edge to the nearest wall or box, m; negative where it overlaps one. Per-example.

    position: (2,) m, the disc's centre; boxes: (K, 4). A centre inside a box gives -radius.
    """
    walls = half_size_m - jnp.max(jnp.abs(position))
    nearest = jnp.clip(position, boxes[:, 0:2], boxes[:, 2:4])
    to_boxes = jnp.min(jnp.linalg.norm(position - nearest, axis=-1), initial=jnp.inf)
    return jnp.minimum(walls, to_boxes) - radius_m


def cast_rays(origins: Array, directions: Array, boxes: Array, half_size_m: float, range_m: float) -> Array:
    """Distance along each ray to the room's walls or the nearest box, capped at range_m. Per-example.

    origins: (R, 2) m, inside the room; directions: (R, 2) unit vectors; boxes: (K, 4). Returns
    (R,) m. Slab test: a ray meets a box where its parameter intervals inside the x and y slabs
    overlap at t >= 0; an origin inside a box gives 0. The walls are the room's exit point.
    """
    direction = jnp.where(jnp.abs(directions) < _TINY, jnp.where(directions < 0, -_TINY, _TINY), directions)
    inv = 1.0 / direction
    wall_t = (jnp.where(direction > 0, half_size_m, -half_size_m) - origins) * inv
    to_wall = jnp.min(wall_t, axis=-1)
    lo = (boxes[None, :, 0:2] - origins[:, None, :]) * inv[:, None, :]  # (R, K, 2)
    hi = (boxes[None, :, 2:4] - origins[:, None, :]) * inv[:, None, :]
    t_near = jnp.max(jnp.minimum(lo, hi), axis=-1)
    t_far = jnp.min(jnp.maximum(lo, hi), axis=-1)
    hit = (t_near <= t_far) & (t_far >= 0.0)
    to_boxes = jnp.min(jnp.where(hit, jnp.maximum(t_near, 0.0), jnp.inf), axis=-1, initial=jnp.inf)
    return jnp.clip(jnp.minimum(to_wall, to_boxes), 0.0, range_m)


def reward_sum(tof: Array, motors: Array, alpha: float) -> Array:
    """The ToF experiment's reward: tof (..., 4) in [0, 1], motors (..., 2) -> (...) float32."""
    total = motors[..., 0] + motors[..., 1]
    motion = jnp.where(total > 0, total, 2.0 * total)
    return alpha * (2.0 * jnp.min(tof, axis=-1) - 1.0) + (1.0 - alpha) * motion


def reward_product(tof: Array, motors: Array, alpha: float) -> Array:
    """The camera experiment's reward: tof (..., 4) in [0, 1], motors (..., 2) -> (...) float32."""
    product = motors[..., 0] * motors[..., 1]
    motion = jnp.where((motors[..., 0] > 0) | (motors[..., 1] > 0), product, -product)
    return alpha * (2.0 * jnp.min(tof, axis=-1) - 1.0) + (1.0 - alpha) * motion


def wall_frame_point(half_size_m: float, corner: Array, along_x: Array, u: Array, v: Array) -> Array:
    """The room point (2,) x, y of (u, v) in a corner's wall frame. Per-example.

    corner (2,): the corner's signs (+-1, +-1); along_x: the wall is the corner's horizontal one
    (y = corner_y L/2) if true, else its vertical one. u runs along that wall from the corner's
    other wall, v away from the wall, both into the room.
    """
    def coord(sign, d):  # the room coordinate d in from the wall at sign L/2
        return sign * (half_size_m - d)

    as_x = jnp.stack([coord(corner[0], u), coord(corner[1], v)])
    as_y = jnp.stack([coord(corner[0], v), coord(corner[1], u)])
    return jnp.where(along_x, as_x, as_y).astype(jnp.float32)


def wall_frame_box(half_size_m: float, corner: Array, along_x: Array, u: tuple, v: tuple) -> Array:
    """The room box (4,) x_min, y_min, x_max, y_max of u in [u[0], u[1]], v in [v[0], v[1]] in a
    corner's wall frame (`wall_frame_point`). Per-example."""
    a = wall_frame_point(half_size_m, corner, along_x, u[0], v[0])
    b = wall_frame_point(half_size_m, corner, along_x, u[1], v[1])
    return jnp.concatenate([jnp.minimum(a, b), jnp.maximum(a, b)])


def pocket_box(half_size_m: float, corner: Array, along_x: Array, width_m: Array, length_m: Array,
               thickness_m: Array, end_gap_m: Array, depth_m: Array) -> tuple[Array, Array]:
    """A dead-end alcove at a room corner: the box (4,) x_min, y_min, x_max, y_max and a point (2,). Per-example.

    In the corner's wall frame (`wall_frame_point`: u along the channel from the other wall, v
    across it from the channel's wall) the box spans u in [end_gap, end_gap + length], v in
    [width, width + thickness], and the point is (depth, width / 2).
    """
    box = wall_frame_box(half_size_m, corner, along_x, (end_gap_m, end_gap_m + length_m),
                         (width_m, width_m + thickness_m))
    return box, wall_frame_point(half_size_m, corner, along_x, depth_m, 0.5 * width_m)


def bay_boxes(half_size_m: float, corner: Array, along_x: Array, centre_m: Array, width_m: Array,
              sides_m: Array, gaps_m: Array, depths_m: Array, start_m: Array) -> tuple[Array, Array]:
    """A bay between two boxes at a wall: the boxes (2, 4) x_min, y_min, x_max, y_max and a point (2,).
    Per-example.

    In the wall frame of `wall_frame_point` the bay is centred at u = centre_m, its boxes' facing
    sides width_m apart; box 0 spans u in [centre - width / 2 - sides_m[0], centre - width / 2],
    box 1 u in [centre + width / 2, centre + width / 2 + sides_m[1]], box i v in [gaps_m[i],
    gaps_m[i] + depths_m[i]]; the point is (centre_m, start_m).
    """
    low, high = centre_m - 0.5 * width_m, centre_m + 0.5 * width_m
    spans = ((low - sides_m[0], low), (high, high + sides_m[1]))
    boxes = jnp.stack([wall_frame_box(half_size_m, corner, along_x, spans[i], (gaps_m[i], gaps_m[i] + depths_m[i]))
                       for i in range(2)])
    return boxes, wall_frame_point(half_size_m, corner, along_x, centre_m, start_m)


def delta_table(speed_delta: float) -> np.ndarray:
    """Action space 1: (9, 2) changes of (m_left, m_right), action 3 i + j -> ((i - 1), (j - 1)) delta."""
    steps = np.array([-speed_delta, 0.0, speed_delta], np.float32)
    return np.stack(np.meshgrid(steps, steps, indexing="ij"), axis=-1).reshape(9, 2)


def motor_command(config: ExplorerConfig, motors: Array, action: Array) -> Array:
    """The motor speeds an action sets: motors (2,) before, action () int32 or (2,) float32 -> (2,).

    Per-example; see the module docstring's action table.
    """
    if config.action_space == 0:  # static config
        return jnp.clip(jnp.asarray(action, jnp.float32), -1.0, 1.0)
    index = jnp.clip(action, 0, NUM_ACTIONS[config.action_space] - 1)
    if config.action_space == 1:
        return jnp.clip(motors + jnp.asarray(delta_table(config.speed_delta))[index], -1.0, 1.0)
    return jnp.asarray(PRESETS[config.action_space], jnp.float32)[index]


@dataclasses.dataclass(frozen=True)
class Explorer:
    """ExplorerBot in its obstacle room as a pure-JAX env; see the module docstring for the spec."""

    config: ExplorerConfig = ExplorerConfig()

    @property
    def spec(self) -> EnvSpec:
        c = self.config
        if c.action_space == 0:
            action = Box(low=(-1.0, -1.0), high=(1.0, 1.0))
        else:
            action = Discrete(NUM_ACTIONS[c.action_space])
        return EnvSpec(obs_shape=(FRAME_SIZE * c.history,), action=action, max_steps=c.max_steps)

    @property
    def obs_names(self) -> tuple[str, ...]:
        frame = ("mot_left", "mot_right") + tuple(f"tof{i + 1}" for i in range(NUM_SENSORS))
        return tuple(f"{name}_t-{k}" for k in range(self.config.history) for name in frame)

    def sensor_rays(self, pose: Array) -> tuple[Array, Array]:
        """The ToF rays at a pose: (3,) -> origins (4, 2) m on the rim, unit directions (4, 2)."""
        bearing = pose[2] + jnp.deg2rad(jnp.asarray(self.config.sensor_angles_deg, jnp.float32))
        directions = jnp.stack([jnp.cos(bearing), jnp.sin(bearing)], axis=-1)
        return pose[None, 0:2] + self.config.robot_radius_m * directions, directions

    def true_readings(self, pose: Array, boxes: Array) -> Array:
        """Noise-free ToF readings at a pose: (4,) float32 in [0, 1], 1 = nothing within range."""
        c = self.config
        origins, directions = self.sensor_rays(pose)
        return cast_rays(origins, directions, boxes, c.half_size_m, c.sensor_range_m) / c.sensor_range_m

    def _sense(self, key: Key, pose: Array, boxes: Array, dusty_sensor: Array) -> Array:
        """Measured readings: the true ones with noise, and the dusty sensor's zeros. (4,) float32."""
        c = self.config
        key_noise, key_dust = jax.random.split(key)
        readings = self.true_readings(pose, boxes)
        noise = c.sensor_noise_std * jax.random.normal(key_noise, (NUM_SENSORS,), jnp.float32)
        readings = jnp.clip(readings + noise, 0.0, 1.0)
        dusty_now = jax.random.bernoulli(key_dust, c.dusty_step_prob)
        return jnp.where(dusty_now & (jnp.arange(NUM_SENSORS) == dusty_sensor), 0.0, readings)

    def _reward(self, tof: Array, motors: Array) -> Array:
        c = self.config
        rule = reward_sum if c.reward == "sum" else reward_product
        return rule(tof, motors, c.alpha).astype(jnp.float32)

    def draw_boxes(self, key: Key, position: Array) -> Array:
        """Obstacles clear of a start disc at `position` (2,) m: (K, 4) float32. Per-example."""
        c = self.config
        shape = (c.num_obstacles, c.obstacle_candidates)
        key_size, key_centre = jax.random.split(key)
        size = jax.random.uniform(key_size, shape + (2,), jnp.float32, c.obstacle_min_m, c.obstacle_max_m)
        room = c.half_size_m - 0.5 * size
        centre = jax.random.uniform(key_centre, shape + (2,), jnp.float32, -1.0, 1.0) * room
        candidates = jnp.concatenate([centre - 0.5 * size, centre + 0.5 * size], axis=-1)  # (K, M, 4)
        nearest = jnp.clip(position, candidates[..., 0:2], candidates[..., 2:4])
        clear = jnp.linalg.norm(position - nearest, axis=-1) >= c.robot_radius_m + c.start_clearance_m
        first = jnp.argmax(clear, axis=-1)
        chosen = jnp.take_along_axis(candidates, first[:, None, None], axis=1)[:, 0]
        corner = jnp.full((4,), -c.half_size_m, jnp.float32)
        return jnp.where(jnp.any(clear, axis=-1)[:, None], chosen, corner)

    def draw_pose(self, key: Key) -> Array:
        """A start pose uniform over the room, start_clearance_m from the walls: (3,) float32."""
        c = self.config
        key_position, key_heading = jax.random.split(key)
        reach = c.half_size_m - c.robot_radius_m - c.start_clearance_m
        position = jax.random.uniform(key_position, (2,), jnp.float32, -reach, reach)
        heading = jax.random.uniform(key_heading, (1,), jnp.float32, -math.pi, math.pi)
        return jnp.concatenate([position, heading])

    def reset_at(self, key: Key, pose: Array, boxes: Array | None = None) -> State:
        """Start an episode at `pose` (3,) x, y m, heading rad. Per-example.

        The position is clipped into the room; the obstacles are drawn from `key` clear of it,
        unless `boxes` (K, 4) m are given (then the caller keeps the disc off them).
        """
        c = self.config
        key_room, key_dust, key_sensors, key_next = jax.random.split(key, 4)
        inside = c.half_size_m - c.robot_radius_m
        pose = jnp.asarray(pose, jnp.float32)
        pose = jnp.concatenate([jnp.clip(pose[0:2], -inside, inside), wrap_angle(pose[2:3])])
        boxes = self.draw_boxes(key_room, pose[0:2]) if boxes is None else jnp.asarray(boxes, jnp.float32)
        key_has_dust, key_which = jax.random.split(key_dust)
        has_dust = jax.random.bernoulli(key_has_dust, c.dusty_episode_prob)
        dusty_sensor = jnp.where(has_dust, jax.random.randint(key_which, (), 0, NUM_SENSORS), -1)
        motors = jnp.zeros((2,), jnp.float32)
        frame = jnp.concatenate([motors, self._sense(key_sensors, pose, boxes, dusty_sensor)])
        history = jnp.tile(frame[None], (c.history, 1))
        info = ExplorerInfo(pose=pose, motors=motors, boxes=boxes, history=history,
                            collisions=jnp.zeros((), jnp.int32), in_contact=jnp.zeros((), bool),
                            dusty_sensor=dusty_sensor.astype(jnp.int32), steps=jnp.zeros((), jnp.int32))
        zero = jnp.zeros((), jnp.float32)
        return start_state(history.reshape(-1), (), info, {"success": zero, "collisions": zero}, key_next)

    def demonstration_policy(self):
        """The teacher of imitation pre-training (`jaxrl_robots.imitation`): the hand-coded controller
        with its tuned gains, mapped to the nearest action of this action space. Batched: obs
        (N, 6 h) -> (N,) int32 ((N, 2) float32 motor speeds in space 0)."""
        from envs_mjx import explorer_policies  # imports this module, so not at the top

        policy = explorer_policies.make_hand_coded_policy(self.config)
        gains = explorer_policies.hand_coded_gains()
        return lambda obs: policy(gains, obs)

    def _pocket_wall(self, keys: Array) -> tuple[Array, Array, Array]:
        """From keys[0:3]: a corner's signs (2,), whether the wall is its horizontal one, and the
        pocket's width w in [pocket_min_m, pocket_max_m] (the frame of `pocket_box`)."""
        c = self.config
        corner = jnp.where(jax.random.bernoulli(keys[0], 0.5, (2,)), 1.0, -1.0)
        along_x = jax.random.bernoulli(keys[1], 0.5)
        width = jax.random.uniform(keys[2], (), jnp.float32, c.pocket_min_m, c.pocket_max_m)
        return corner, along_x, width

    def draw_pocket(self, key: Key) -> tuple[Array, Array]:
        """A dead-end alcove and a start pose inside it: box (4,) m and pose (3,). Per-example.

        See the module docstring ("Pocket rooms"); `pocket_box` is the geometry.
        """
        c = self.config
        keys = jax.random.split(key, 8)
        corner, along_x, width = self._pocket_wall(keys)
        longer = 0.5 * (c.obstacle_min_m + c.obstacle_max_m)
        length = jax.random.uniform(keys[3], (), jnp.float32, longer, c.obstacle_max_m)
        thickness = jax.random.uniform(keys[7], (), jnp.float32, c.obstacle_min_m, c.obstacle_max_m)
        end_gap = jax.random.uniform(keys[4], (), jnp.float32, 0.0, 2 * c.robot_radius_m)
        # Along the channel, from the corner's wall: the disc's centre from touching the closed end
        # plus the margin, to the box's open end.
        near = c.robot_radius_m + c.pocket_margin_m
        depth = jax.random.uniform(keys[5], (), jnp.float32, near, end_gap + length)
        heading = jax.random.uniform(keys[6], (), jnp.float32, -math.pi, math.pi)
        box, position = pocket_box(c.half_size_m, corner, along_x, width, length, thickness, end_gap, depth)
        return box, jnp.concatenate([position, heading[None]])

    def draw_bay(self, key: Key) -> tuple[Array, Array]:
        """A bay between two boxes at a wall and a start pose inside it: boxes (2, 4) m and pose (3,).
        Per-example.

        See the module docstring ("Pocket rooms"); `bay_boxes` is the geometry.
        """
        c = self.config
        keys = jax.random.split(key, 8)
        corner, along_x, width = self._pocket_wall(keys)
        sides = jax.random.uniform(keys[3], (2,), jnp.float32, c.obstacle_min_m, c.obstacle_max_m)
        longer = 0.5 * (c.obstacle_min_m + c.obstacle_max_m)
        depths = jax.random.uniform(keys[4], (2,), jnp.float32, longer, c.obstacle_max_m)
        gaps = jax.random.uniform(keys[5], (2,), jnp.float32, 0.0, 2 * c.robot_radius_m)
        low, high = 0.5 * width + sides[0], c.room_size_m - 0.5 * width - sides[1]
        centre = low + (high - low) * jax.random.uniform(keys[6], (), jnp.float32)
        key_start, key_heading = jax.random.split(keys[7])
        near = c.robot_radius_m + c.pocket_margin_m
        start = jax.random.uniform(key_start, (), jnp.float32, near, jnp.minimum(gaps + depths, c.obstacle_max_m).min())
        heading = jax.random.uniform(key_heading, (), jnp.float32, -math.pi, math.pi)
        boxes, position = bay_boxes(c.half_size_m, corner, along_x, centre, width, sides, gaps, depths, start)
        return boxes, jnp.concatenate([position, heading[None]])

    def reset(self, key: Key) -> State:
        """A random start pose and a new room drawn around it, or (`pocket_prob`) a start in an
        alcove or (`pocket_bay_share` of those) a bay. Per-example."""
        c = self.config
        if c.pocket_prob == 0.0:  # static config: the draws of the default, unchanged
            key_pose, key_start = jax.random.split(key)
            return self.reset_at(key_start, self.draw_pose(key_pose))
        key_pose, key_start, key_pocket, key_use = jax.random.split(key, 4)
        key_room, key_start = jax.random.split(key_start)
        box, pocket_pose = self.draw_pocket(key_pocket)
        use = jax.random.bernoulli(key_use, c.pocket_prob)
        if c.pocket_bay_share > 0.0:  # static: without bays, the draws above alone, unchanged
            key_bay, key_kind = jax.random.split(jax.random.fold_in(key_pocket, 1))
            bay, bay_pose = self.draw_bay(key_bay)
            in_bay = use & jax.random.bernoulli(key_kind, c.pocket_bay_share)
            pocket_pose = jnp.where(in_bay, bay_pose, pocket_pose)
        pose = jnp.where(use, pocket_pose, self.draw_pose(key_pose))
        boxes = self.draw_boxes(key_room, pose[0:2])
        boxes = boxes.at[0].set(jnp.where(use, box, boxes[0])) if c.num_obstacles else boxes
        if c.pocket_bay_share > 0.0:
            boxes = boxes.at[0:2].set(jnp.where(in_bay, bay, boxes[0:2]))
        return self.reset_at(key_start, pose, boxes)

    def _drive(self, info: ExplorerInfo, motors: Array) -> tuple[Array, Array, Array]:
        """Hold `motors` for one control step of sub-steps, undoing blocked moves.

        Returns the pose (3,), collisions () int32 and in_contact () bool after it.
        """
        c = self.config

        def substep(_, carry):
            pose, gap, collisions, in_contact = carry
            moved = integrate(pose, motors, c.physics_dt_s, c.max_wheel_speed_m_s, c.wheel_base_m)
            moved_gap = clearance(moved[0:2], info.boxes, c.half_size_m, c.robot_radius_m)
            blocked = moved_gap < 0.0
            collisions = collisions + (blocked & ~in_contact).astype(jnp.int32)
            # A blocked move keeps only its turn: a disc turning on the spot never overlaps anything.
            position = jnp.where(blocked, pose[0:2], moved[0:2])
            pose, gap = jnp.concatenate([position, moved[2:3]]), jnp.where(blocked, gap, moved_gap)
            return pose, gap, collisions, blocked | (in_contact & (gap <= c.contact_release_m))

        gap = clearance(info.pose[0:2], info.boxes, c.half_size_m, c.robot_radius_m)
        pose, _, collisions, in_contact = jax.lax.fori_loop(
            0, c.substeps, substep, (info.pose, gap, info.collisions, info.in_contact))
        return pose, collisions, in_contact

    def step(self, state: State, action: Array) -> State:
        """One control step. action: () int32 index, or (2,) float32 motor speeds in space 0. Per-example."""
        c = self.config
        info = state.info
        key_sensors, key_next = jax.random.split(state.key)
        motors = motor_command(c, info.motors, action)
        pose, collisions, in_contact = self._drive(info, motors)
        tof = self._sense(key_sensors, pose, info.boxes, info.dusty_sensor)
        history = jnp.concatenate([jnp.concatenate([motors, tof])[None], info.history[:-1]], axis=0)
        steps = info.steps + 1
        truncated = steps >= c.max_steps
        obs = history.reshape(-1)
        new_info = ExplorerInfo(pose=pose, motors=motors, boxes=info.boxes, history=history, collisions=collisions,
                                in_contact=in_contact, dusty_sensor=info.dusty_sensor, steps=steps)
        success = truncated & (collisions == 0)
        return dataclasses.replace(
            state,
            obs=obs,
            reward=self._reward(tof, motors) - c.collision_penalty * (collisions - info.collisions).astype(jnp.float32),
            terminated=jnp.zeros((), bool),
            truncated=truncated,
            final_obs=obs,
            info=new_info,
            metrics={"success": success.astype(jnp.float32), "collisions": collisions.astype(jnp.float32)},
            key=key_next,
        )
