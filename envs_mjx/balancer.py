"""Two-wheel balancer on the slope course of seeds/003 (chapters 4.1-4.5), simulated with MJX.

The robot (chapter 4.1, Appendix A): a box body 0.05 x 0.2 x 0.4 m (x along travel, y across,
z up) of 0.9 kg, its bottom on the wheel axle, and two wheels of radius 0.1 m and 0.4 kg (thin-disk
inertia) on hinge joints at y = +-0.13 m; total height 0.5 m. The course (chapter 4.2, Fig. 10),
in distance travelled by the axle from its start at x = 0: 2 m flat, 2 m down at 20 deg, 2 m
flat, up at 10 deg to the flag at 9 m (3 m of up slope), then a 1 m plateau; the start flat
reaches 1 m behind the start. Model: `envs_mjx/assets/balancer.xml`.

    Observation, (5,) float32:  [0] body angle from vertical theta, rad, > 0 leaning forward (+x)
                                [1] its angular velocity, rad/s
                                [2] wheel angular velocity, rad/s: mean of the two wheel hinge
                                    speeds (relative to the body, what an encoder reads)
                                [3] wheel linear velocity, m/s: d[4]/dt = axle vx * ds/dx, the
                                    axle's speed along the course, > 0 forward
                                [4] distance travelled s, m: arc length of the course polyline
                                    from x = 0 to the axle's x (negative behind the start)
    Action, Box (1,) float32:   common wheel acceleration command a in [-4, 4] m/s^2 (chapter 4.4;
                                the thesis writes "m^2/s"), clipped to the bound; see Actuation
    Reward (thesis eq. 3.1):    -(exp(2 (X + 0.05)^2) + 1) + 2 Y + 4 Z, with X the body angle,
                                Y the distance and Z the wheel linear velocity (chapter 4.5's
                                list), of the state after the step. The thesis says the 0.05
                                offset rewards "the red body tilts forward a little", so its X is
                                positive leaning *backward*: X = -obs[0], Y = obs[4], Z = obs[3].
                                Plus two terminal terms of ours (see Terminal rewards):
                                - `fall_penalty` on a fall or on driving off the back, and
                                + `flag_bonus` on reaching the flag.
    Termination:                |theta| > `fall_angle_deg` (45 deg: fell), s >= `flag_distance_m`
                                (9 m: the flag, metrics["success"] = 1), s < `back_limit_m`
                                (drove off the back of the course), or a non-finite state
    Time limit:                 `max_steps` = 1500 actions, 30 s (truncated)
    Reset:                      at rest on the start flat, theta uniform in +-`reset_pitch_rad`
    Physics (State.physics):    the `mjx.Data`; its `ctrl` holds the wheel speed targets

Terminal rewards (a modelling choice; the thesis does not say how its episodes end): eq. (3.1)
alone makes ending an episode early attractive. Near the start it pays about -2 per step, so
falling at once (return 0 from there) beats balancing in place; near the flag it pays about
2 * 9 = +18 per step, so creeping up to the flag and never touching it beats arriving. In the
thesis's PyBullet task a fallen body presumably kept scoring the balance term lying down
(-100 to -190 per step at 90 deg), which punished a fall hard. Here the episode ends instead, and the
falling step adds -`fall_penalty` (200: at gamma = 0.99 at least the value of -2 per step forever,
so no fall is better than living); the arriving step adds `flag_bonus` (2000: above the value
of hovering just before the flag, 16 / (1 - 0.99) = 1600). Both are settings (env.params).

The lying body (`lying_discount`, a setting; 0 by default): the thesis's reading of a fall without
an end to the episode. With `lying_discount` = d > 0 the falling (or backing-off) step also scores
eq. (3.1) of the body lying flat there (X = -+90 deg on the side it fell, or leans to where it
backs off upright; Y its distance; Z = 0: about -103 per step forward, -192 backward, + 2 Y) for
each step left to the time limit, discounted by d from the next step on (`lying_tail`). With d =
the learner's gamma this is the value of an absorbing lying state scored to the time limit, folded
into one transition, so a fall costs what lying there would (about -10 000 to -19 000 at 0.99 near
the start) without simulating the steps of a body on the ground (the planar model's body cannot
touch it).

The thesis's own setting (experiments/balancer_ddpg_thesis.toml, balancer_d4pg_thesis.toml):
`fall_penalty` = `flag_bonus` = 0 is eq. (3.1) alone (seeds/003 chapter 4.5, the only reward it
states). Its episode ends where it states one: at the flag, "if the distance is about 9 meters,
the robot arrives at the red flag" (chapter 4.3; `flag_distance_m`). It states no fall, time limit
or back limit ("a big angle (e.g. +-70 deg) means the robot almost fall down", chapter 4.3, is no
end), so those stay ours: `fall_angle_deg` 45 (the body cannot touch the terrain here, see below),
`back_limit_m` -0.9 (the end of the modelled course) and `max_steps` 1500 (30 s).

Actuation: each wheel has a MuJoCo `velocity` servo, torque kv (w* - w) clipped to
+-`torque_limit_nm` (kv = 1 N m s/rad, 1 N m), on the hinge speed w relative to the body. The
command is an acceleration of the target: in each physics step w* += (a / r) dt, clipped to
+-`max_wheel_speed_rad_s`, so a = 0 holds the wheel speed and a constant a ramps it at a / r
rad/s^2 (the rim at a m/s^2 relative to the body) as far as the torque limit allows. A torque
proportional to a was the other choice; it makes "acceleration" a force whose effect depends on
the load, and a velocity servo is what PyBullet's velocity control (the thesis's simulator)
provides. The servo's damping is integrated implicitly (implicitfast), so it is stable at
dt = 0.005 s; 1 N m is above what the 10 deg climb needs (0.29 N m over both wheels) and near the
friction limit (mu N r = 0.83 N m a wheel).

Simulation choices (docs/envs.md; the MJX notes of the project's shared folder, section 2):
  * Planar root (slide x, slide z, hinge pitch): the course is a 2-D profile (Fig. 10), so roll
    and yaw are left out; 5 DOF.
  * Terrain: one rotated box per segment, top face on the polyline (planes are infinite, and
    hfields gave contact chatter). Wheels collide as spheres of radius 0.1 (kinematically a disk
    on a 2-D profile; MJX has no cylinder-box collision), with a visual cylinder.
  * Only wheel-terrain pairs collide (contype/conaffinity): 2 x 5 = 10 contact slots. The body
    never touches the terrain; the episode ends at 45 deg instead.
  * dt = 0.005 s, `substeps` = 4 physics steps per action (50 Hz control); Newton solver,
    4 iterations, 8 line-search iterations (iterations = 1 blows up on this model), implicitfast.
  * The physics runs in JAX's default float dtype (float64 under `jax_enable_x64`); in float32
    round-off grows after the kinks of the course, so policies should not rely on exact replay.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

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

ASSET_PATH = Path(__file__).parent / "assets" / "balancer.xml"
# Course segments (length along the surface m, slope deg, > 0 uphill) from x = COURSE_START_X_M.
COURSE = ((3.0, 0.0), (2.0, -20.0), (2.0, 0.0), (3.0, 10.0), (1.0, 0.0))
COURSE_START_X_M = -1.0
WHEEL_RADIUS_M = 0.1
# The thesis's 21 discrete actions (chapter 4.4), m/s^2.
DISCRETE_ACCELS = tuple(round(-4.0 + 0.4 * i, 1) for i in range(21))
# qpos / qvel slots of the planar model.
ROOT_X, ROOT_Z, PITCH, WHEEL_LEFT, WHEEL_RIGHT = range(5)


def course_vertices() -> np.ndarray:
    """Corners of the course polyline, (len(COURSE) + 1, 2) float64 (x, z), metres."""
    points = [(COURSE_START_X_M, 0.0)]
    for length_m, slope_deg in COURSE:
        x, z = points[-1]
        angle = math.radians(slope_deg)
        points.append((x + length_m * math.cos(angle), z + length_m * math.sin(angle)))
    return np.asarray(points)


def _course_arc_length() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertex x (K+1,), arc length at each vertex measured from x = 0 (K+1,), ds/dx per segment (K,)."""
    vertices = course_vertices()
    lengths = np.asarray([length for length, _ in COURSE])
    arc = np.concatenate([[0.0], np.cumsum(lengths)])
    arc = arc - np.interp(0.0, vertices[:, 0], arc)
    sec = 1.0 / np.cos(np.radians([slope for _, slope in COURSE]))
    return vertices[:, 0], arc, sec


def course_distance(x: Array) -> tuple[Array, Array]:
    """Distance travelled along the course at axle x, and ds/dx there; elementwise, metres.

    Beyond the ends of the course the distance continues with ds/dx = 1.
    """
    xs, arc, sec = (jnp.asarray(v, x.dtype) for v in _course_arc_length())
    inside = jnp.clip(x, xs[0], xs[-1])
    distance = jnp.interp(inside, xs, arc) + (x - inside)
    segment = jnp.clip(jnp.searchsorted(xs, x) - 1, 0, len(COURSE) - 1)
    slope_factor = jnp.where(x == inside, sec[segment], 1.0)
    return distance, slope_factor


def flag_x_m(flag_distance_m: float = 9.0) -> float:
    """The axle x at which the course distance reaches `flag_distance_m`."""
    xs, arc, _ = _course_arc_length()
    return float(np.interp(flag_distance_m, arc, xs))


@dataclasses.dataclass(frozen=True)
class BalancerConfig:
    """Static settings of the balancer task (changing one recompiles)."""

    # Not a field: the range of each numeric setting, for envs_mjx.core.check_settings.
    RANGES = setting_ranges(positive="timestep_s substeps solver_iterations ls_iterations accel_limit servo_kv "
                                     "torque_limit_nm max_wheel_speed_rad_s flag_distance_m max_steps",
                            non_negative="reset_pitch_rad fall_penalty flag_bonus", finite="back_limit_m",
                            fall_angle_deg=Range(0.0, 180.0, low_open=True), lying_discount=Range(0.0, 1.0))

    timestep_s: float = 0.005  # physics step, s
    substeps: int = 4  # physics steps per action (50 Hz control)
    solver_iterations: int = 4  # Newton iterations (>= 2 needed; 1 blows up)
    ls_iterations: int = 8  # Newton line-search iterations
    accel_limit: float = 4.0  # |wheel acceleration command| bound, m/s^2 (chapter 4.4)
    servo_kv: float = 1.0  # wheel speed servo gain, N m s/rad
    torque_limit_nm: float = 1.0  # wheel torque bound, N m per wheel
    max_wheel_speed_rad_s: float = 50.0  # wheel speed target bound, rad/s (5 m/s at the rim)
    fall_angle_deg: float = 45.0  # |body angle| beyond which the robot has fallen, deg
    flag_distance_m: float = 9.0  # distance of the flag along the course, m
    back_limit_m: float = -0.9  # distance behind the start that ends the episode, m
    reset_pitch_rad: float = 0.05  # reset draws the body angle in [-this, this], rad
    fall_penalty: float = 200.0  # subtracted from the reward of a step that falls or backs off
    flag_bonus: float = 2000.0  # added to the reward of the step that reaches the flag
    lying_discount: float = 0.0  # > 0: a fall also scores the lying body's eq. 3.1 to the time limit (`lying_tail`)
    max_steps: int = 1500  # time limit, actions (30 s)


def load_model(config: BalancerConfig = BalancerConfig()) -> mujoco.MjModel:
    """The MuJoCo C model of the XML with the config's timestep, solver and servo settings."""
    model = mujoco.MjModel.from_xml_path(str(ASSET_PATH))
    model.opt.timestep = config.timestep_s
    model.opt.iterations = config.solver_iterations
    model.opt.ls_iterations = config.ls_iterations
    model.actuator_gainprm[:, 0] = config.servo_kv
    model.actuator_biasprm[:, 2] = -config.servo_kv
    model.actuator_forcerange[:] = (-config.torque_limit_nm, config.torque_limit_nm)
    return model


@functools.lru_cache(maxsize=16)
def _mjx_model(config: BalancerConfig, dtype_name: str) -> mjx.Model:
    # Built once per config and float dtype (put_model takes the dtype of the x64 setting), as
    # concrete arrays even when first asked for inside a trace, so the cache never holds tracers.
    del dtype_name
    with jax.ensure_compile_time_eval():
        return mjx.put_model(load_model(config))


def _physics_dtype_name() -> str:
    return jnp.dtype(jax.dtypes.canonicalize_dtype(jnp.float64)).name


@pytree_dataclass
class BalancerInfo:
    steps: Array  # () int32, actions taken in this episode


def observe(data: mjx.Data) -> Array:
    """The (5,) float32 observation of the module docstring from the MJX data. Per-example."""
    qpos, qvel = data.qpos, data.qvel
    distance, slope_factor = course_distance(qpos[ROOT_X])
    wheel_speed = 0.5 * (qvel[WHEEL_LEFT] + qvel[WHEEL_RIGHT])
    obs = jnp.stack([qpos[PITCH], qvel[PITCH], wheel_speed, qvel[ROOT_X] * slope_factor, distance])
    return obs.astype(jnp.float32)


def reward_eq_3_1(obs: Array) -> Array:
    """Thesis eq. (3.1) of an observation: X = -obs[0] (backward lean), Y = obs[4], Z = obs[3]."""
    x_angle, y_distance, z_speed = -obs[0], obs[4], obs[3]
    return -(jnp.exp(2.0 * (x_angle + 0.05) ** 2) + 1.0) + 2.0 * y_distance + 4.0 * z_speed


def lying_tail(obs: Array, steps_left: Array, discount: float) -> Array:
    """The eq. (3.1) reward a body lying flat where `obs` fell would score in each of the
    `steps_left` steps left to the time limit, summed with `discount` per step from the next step
    on: sum_{i=1..k} discount^i r_lie (k = steps_left). Lying: X = -+90 deg on the side of the lean
    (obs[0] >= 0 forward; a body that backs off the course upright lies on the side it leans to),
    Y = obs[4], Z = 0. obs (5,), steps_left () int; returns () float32."""
    x_angle = jnp.where(obs[0] >= 0, -0.5 * math.pi, 0.5 * math.pi)
    lying = reward_eq_3_1(jnp.stack([-x_angle, 0.0, 0.0, 0.0, obs[4]]))
    k = steps_left.astype(jnp.float32)
    # 1 - d^k as -expm1(k log d): in float32 the plain form loses digits as d nears 1.
    total = k if discount == 1.0 else -discount * jnp.expm1(k * math.log(discount)) / (1.0 - discount)
    return (lying * total).astype(jnp.float32)


def step_reward(config: BalancerConfig, obs: Array, finite: Array, fell: Array, reached: Array,
                backed_off: Array, steps: Array) -> Array:
    """The reward of the step that led to `obs`, () float32: eq. (3.1) (0 where the state is not
    `finite`; obs is then zeros), minus `fall_penalty` on a fall or backing off, plus `flag_bonus`
    at the flag, plus, where `lying_discount` > 0, the lying body's `lying_tail` on a fall or
    backing off. steps: () int, actions taken in the episode including this one."""
    c = config
    ended_down = fell | backed_off
    reward = jnp.where(finite, reward_eq_3_1(obs), 0.0) - c.fall_penalty * ended_down + c.flag_bonus * reached
    if c.lying_discount > 0.0:
        tail = lying_tail(obs, jnp.maximum(c.max_steps - steps, 0), c.lying_discount)
        reward = reward + jnp.where(ended_down, tail, 0.0)
    return reward.astype(jnp.float32)


@dataclasses.dataclass(frozen=True)
class Balancer:
    """The thesis's balancing task, continuous action; see the module docstring for the spec."""

    config: BalancerConfig = BalancerConfig()

    @property
    def spec(self) -> EnvSpec:
        limit = self.config.accel_limit
        return EnvSpec(obs_shape=(5,), action=Box(low=(-limit,), high=(limit,)), max_steps=self.config.max_steps)

    @property
    def model(self) -> mjx.Model:
        """The mjx.Model, built once per config and float dtype; static to jit (a constant)."""
        return _mjx_model(self.config, _physics_dtype_name())

    def command(self, action: Array) -> Array:
        """Wheel acceleration command, () m/s^2, of a (1,) action: clipped to the bound."""
        limit = self.config.accel_limit
        return jnp.clip(jnp.reshape(action, (-1,))[0], -limit, limit)

    def reset(self, key: Key) -> State:
        """At rest at x = 0, body angle uniform in +-reset_pitch_rad. Per-example."""
        key_pitch, key_next = jax.random.split(key)
        model = self.model
        data = mjx.make_data(model)
        bound = self.config.reset_pitch_rad
        pitch = jax.random.uniform(key_pitch, (), minval=-bound, maxval=bound)
        data = data.replace(qpos=data.qpos.at[PITCH].set(pitch.astype(data.qpos.dtype)))
        obs = observe(data)
        zero = jnp.zeros((), jnp.float32)
        metrics = {"success": zero, "fell": zero, "distance_m": obs[4]}
        return start_state(obs, data, BalancerInfo(steps=jnp.zeros((), jnp.int32)), metrics, key_next)

    def step(self, state: State, action: Array) -> State:
        """Apply the command for `substeps` physics steps. action: as `spec.action`. Per-example."""
        c = self.config
        model = self.model
        accel = self.command(action)
        ramp = (accel / WHEEL_RADIUS_M * c.timestep_s).astype(state.physics.ctrl.dtype)

        def physics_step(_, data):
            target = jnp.clip(data.ctrl + ramp, -c.max_wheel_speed_rad_s, c.max_wheel_speed_rad_s)
            stepped = mjx.step(model, data.replace(ctrl=target))
            # Under x64 mjx.step returns int64 contact indices for make_data's int32: keep the
            # carry's dtypes so the loop (and a learner's scan) sees one type.
            return jax.tree.map(lambda new, old: new.astype(old.dtype), stepped, data)

        data = jax.lax.fori_loop(0, c.substeps, physics_step, state.physics)
        obs = observe(data)
        finite = jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel))
        fell = (jnp.abs(obs[0]) > math.radians(c.fall_angle_deg)) | ~finite
        reached = (obs[4] >= c.flag_distance_m) & ~fell
        backed_off = obs[4] < c.back_limit_m
        steps = state.info.steps + 1
        # A blown-up state ends the episode as a fall, with finite numbers for the learner.
        obs = jnp.where(finite, obs, 0.0)
        reward = step_reward(c, obs, finite, fell, reached, backed_off, steps)
        return dataclasses.replace(
            state,
            obs=obs,
            reward=reward,
            terminated=fell | reached | backed_off,
            truncated=steps >= c.max_steps,
            final_obs=obs,
            physics=data,
            info=BalancerInfo(steps=steps),
            metrics={
                "success": reached.astype(jnp.float32),
                "fell": fell.astype(jnp.float32),
                "distance_m": obs[4],
            },
        )


@dataclasses.dataclass(frozen=True)
class BalancerDiscrete(Balancer):
    """The balancer with the thesis's 21 actions: index i commands DISCRETE_ACCELS[i] m/s^2."""

    @property
    def spec(self) -> EnvSpec:
        return EnvSpec(obs_shape=(5,), action=Discrete(len(DISCRETE_ACCELS)), max_steps=self.config.max_steps)

    def command(self, action: Array) -> Array:
        """() int32 index in [0, 21), clipped into it -> () m/s^2."""
        index = jnp.clip(jnp.reshape(action, ()), 0, len(DISCRETE_ACCELS) - 1)
        return jnp.asarray(DISCRETE_ACCELS, jnp.float32)[index]
