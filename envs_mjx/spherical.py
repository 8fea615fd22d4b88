"""Spherical robot following closed curves (seeds/002, sections 1 and 4), simulated with MJX.

The robot (section 1, Fig. 1): a spherical shell (R_out 0.15 m, 0.6 kg) rolling on the floor;
inside, a platform (1.2 kg, centre of mass 6 cm below the shell centre) on a ball joint at the
centre; under it a fork (0.15 kg) turned about the platform's vertical axis by the fork motor;
in the fork a wheel (r 0.04 m, 0.1 kg) spun by the wheel motor and rolling without slip on the
inside of the shell (R_in 0.145 m). A desk-sized robot of 2.05 kg. Model:
`envs_mjx/assets/spherical_robot.xml`; choices and measurements in docs/spherical.md.

    Observation, (36 + 2n,) float32, eq. (4.1), n = `num_points`:
        [0:3]   v_w, absolute velocity of the wheel centre, m/s (world frame)
        [3:6]   v_p, absolute velocity of the platform centre (= the shell centre), m/s
        [6:9]   v_s, absolute velocity of the shell centre, m/s (the model pins the platform
                at the shell centre, so v_p = v_s; both kept, as the paper lists both)
        [9:12]  w_w, [12:15] w_p, [15:18] w_s: absolute angular velocities of the wheel,
                platform and shell, rad/s (world frame)
        [18:27] M_w, [27:36] M_p: orientation matrices of the wheel and the platform, row-major
        [36:]   r_1 .. r_n: the n curve points after the robot's current curve segment,
                (x, y) each, relative to the shell centre, in the robot's heading frame, m
    Action, Box (2,) float32: [0] fork motor command in [-1, 1] (the actor's tanh head),
                [1] wheel motor command in [0, 1] (the sigmoid head: forward only, section 5);
                each is the motor's torque as a fraction of its stall torque (`fork_torque_nm`,
                `wheel_torque_nm`); the motors' back-EMF is joint damping. The fork command
                is rate-limited: it moves at most `fork_slew` per action towards the asked value.
    Reward, eqs. (4.3)-(4.5), our reading (the print is garbled; docs/spherical.md):
                h_e the distance to the curve, d the platform's horizontal velocity along the
                curve's direction v_d (point 0 to point 1), m/s;
                r = 10 + r_v(d)               if h_e < 0.01 m
                r = 1 / (4 h_e) - 15 + r_v(d) if 0.01 <= h_e < 0.1   (10 at 0.01: continuous)
                r = -15                        if h_e >= 0.1, or speed < `min_speed` (stopped)
                r_v(d) = w ((d / `speed_scale`)^(1/3) - 1) for d >= 0 (0 at full speed along
                the curve, -w stopped), -20 for d < 0 (backwards); w = `speed_weight`, the
                print's 10 (a larger w, ours, trades accuracy for speed)
    Termination: h_e >= `lose_distance_m` (0.1 m, section 4), a lap of the curve completed
                (metrics["success"] = 1), or a non-finite state; truncation at `max_steps`
                (t_max, 60 s at 20 Hz)
    Reset:      a curve (random, eqs. (4.6)-(4.8), or a classic one by `curve`), the robot at
                rest on a random point of it, heading to the next point (Algorithm 1, line 5).
                Drawing a random curve (rejection sampling) costs about 0.4 ms on a CPU, and the
                auto-reset wrapper computes a reset at every step, so training draws from a bank
                of `curve_bank` curves made once from `curve_seed`; held-out evaluation should
                use fresh curves (curve_bank = 0) or another seed. `polygon_share` (ours) makes
                that share of the bank random rectangles, whose 90 deg corners the paper's
                random curves never have.

Heading frame (a modelling choice): the paper expresses the points in "the frame attached to
the platform". In this model the fork motor turns the fork against the platform's 30 times
larger yaw inertia, so the platform hardly yaws while the robot turns: its frame says little
about where the robot goes. We use the horizontal frame of the fork, whose x axis is the
wheel's rolling direction, i.e. the direction of travel; M_w and M_p are observed as the paper
lists them.

Metrics (section 5): `error` eq. (5.1), the mean distance to the curve over the episode's
steps divided by the desired length; `path_pct` eq. (5.2), points passed (Fig. 7: the robot's
projection on the curve at or past a point while h_e < 0.1) over the curve's points, x 100;
`length_m` the length travelled (l) and `desired_length_m` (l_d).

Baseline: `stanley_policy`, a hand-written path follower on the same observation.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from envs_mjx import trajectories
from envs_mjx.core import Array, Box, EnvSpec, Key, State, pytree_dataclass, setting_ranges, start_state

ASSET_PATH = Path(__file__).parent / "assets" / "spherical_robot.xml"
SHELL_RADIUS_M = 0.15
INNER_RADIUS_M = 0.145
WHEEL_RADIUS_M = 0.04
CURVES = ("random", "rectangle", "circle", "lemniscate")
BODY_FEATURES = 36  # observation features before the curve points (velocities, orientations)
# qpos / qvel layout: shell free joint (qpos 0:7, qvel 0:6), platform ball (qpos 7:11, qvel 6:9),
# fork hinge (qpos 11, qvel 9), wheel hinge (qpos 12, qvel 10).
FORK_QPOS, WHEEL_QPOS = 11, 12
FORK_QVEL, WHEEL_QVEL = 9, 10
SHELL, PLATFORM, FORK, WHEEL = 1, 2, 3, 4  # body ids


def obs_features(num_points: int) -> int:
    """The observation width for n curve points, 36 + 2n (eq. 4.1)."""
    return BODY_FEATURES + 2 * num_points


@dataclasses.dataclass(frozen=True)
class SphericalConfig:
    """Static settings of the spherical-robot task (changing one recompiles)."""

    # Not a field: the range of each numeric setting, for envs_mjx.core.check_settings.
    RANGES = setting_ranges(positive="timestep_s substeps solver_iterations ls_iterations fork_torque_nm "
                                     "wheel_torque_nm fork_slew num_points curve_points lose_distance_m band_m "
                                     "speed_scale track_window max_steps",
                            non_negative="fork_damping wheel_damping curve_bank curve_seed min_speed speed_weight",
                            unit="polygon_share")

    timestep_s: float = 0.005  # physics step, s
    substeps: int = 10  # physics steps per action (20 Hz control)
    solver_iterations: int = 2  # Newton iterations (the 2-contact model is exact from 1)
    ls_iterations: int = 4  # Newton line-search iterations
    fork_torque_nm: float = 0.01  # fork motor stall torque, N m (action 1)
    wheel_torque_nm: float = 0.06  # wheel motor stall torque, N m (action 1)
    fork_damping: float = 0.004  # fork motor back-EMF, N m s/rad (no-load speed 2.5 rad/s)
    wheel_damping: float = 0.003  # wheel motor back-EMF, N m s/rad (no-load 20 rad/s: 0.83 m/s)
    fork_slew: float = 0.25  # largest change of the fork command per action (full swing in 0.4 s)
    num_points: int = 7  # n, curve points in the observation (the paper's best, Appendix)
    curve: str = "random"  # "random" (eqs. 4.6-4.8) or a classic curve of Table 2
    curve_bank: int = 0  # > 0: random curves come from a bank of this many, drawn once from
    #                      `curve_seed` (cheap resets for training); 0: a fresh curve each reset
    curve_seed: int = 0  # key of the bank's curves
    polygon_share: float = 0.0  # ours: the share of the bank that is random rectangles (90 deg corners,
    #                             `trajectories.random_rectangle`); the rest are eqs. (4.6)-(4.8)'s curves
    curve_points: int = 100  # points per curve (section 4)
    lose_distance_m: float = 0.1  # h_e that ends the episode, m (section 4)
    band_m: float = 0.01  # h_e below which the reward is the top one, m (eq. 4.3)
    min_speed: float = 0.02  # platform speed below which the robot counts as stopped, m/s
    speed_scale: float = 0.83  # speed along the curve at which eq. (4.5)'s term is 0 (no-load), m/s
    speed_weight: float = 10.0  # eq. (4.5)'s coefficient, the print's 10 (ours above it: a speed-aware task)
    track_window: int = 3  # curve segments searched ahead of the current one per step
    max_steps: int = 1200  # t_max in actions (60 s)

    def __post_init__(self):
        if self.curve not in CURVES:
            raise ValueError(f"env.params.curve = {self.curve!r}: must be one of {', '.join(CURVES)}")
        if self.curve_bank < 0:
            raise ValueError(f"env.params.curve_bank = {self.curve_bank}: must be >= 0")
        if not 0.0 <= self.polygon_share <= 1.0:
            raise ValueError(f"env.params.polygon_share = {self.polygon_share}: must be in [0, 1]")
        if self.polygon_share > 0 and self.curve == "random" and self.curve_bank == 0:
            raise ValueError(f"env.params.polygon_share = {self.polygon_share} needs env.params.curve_bank > 0: "
                             "rectangles are drawn into the training bank only")
        if self.num_points < 1 or self.num_points >= self.curve_points:
            raise ValueError(f"env.params.num_points = {self.num_points}: must be in [1, curve_points)")


def load_model(config: SphericalConfig = SphericalConfig()) -> mujoco.MjModel:
    """The MuJoCo C model of the XML with the config's timestep, solver and motor settings."""
    model = mujoco.MjModel.from_xml_path(str(ASSET_PATH))
    model.opt.timestep = config.timestep_s
    model.opt.iterations = config.solver_iterations
    model.opt.ls_iterations = config.ls_iterations
    model.actuator_gear[0, 0] = config.fork_torque_nm
    model.actuator_gear[1, 0] = config.wheel_torque_nm
    model.dof_damping[FORK_QVEL] = config.fork_damping
    model.dof_damping[WHEEL_QVEL] = config.wheel_damping
    return model


@functools.lru_cache(maxsize=16)
def _mjx_model(config: SphericalConfig, dtype_name: str) -> mjx.Model:
    # One per config and float dtype, built as concrete arrays even inside a trace (see balancer).
    del dtype_name
    with jax.ensure_compile_time_eval():
        return mjx.put_model(load_model(config))


# (keys (K,), num_points) -> (K, num_points, 2) float32 random curves of eqs. (4.6)-(4.8): one
# program per shape, however often a table, a command or a test asks (a fresh jit per call would
# trace and compile the rejection loop anew each time).
random_curves = jax.jit(jax.vmap(trajectories.random_curve, in_axes=(0, None)), static_argnums=1)


def _run_now(jitted, *static_args):
    """`jitted(*static_args)`, every argument static, as concrete arrays now, also while a program
    is being traced (a reset inside `jit`): compiled ahead as one XLA program and run. Under
    `jax.ensure_compile_time_eval` the function would run op by op instead, each small op compiled
    on its own (tens of compiles). Ahead-of-time compiling needs jit on, also under `disable_jit`."""
    with jax.disable_jit(False):
        return jitted.lower(*static_args).compile()()


@functools.partial(jax.jit, static_argnums=(0, 1, 2, 3))
def _bank_program(size: int, seed: int, num_points: int, rectangles: int) -> Array:
    keys = jax.random.split(jax.random.key(seed), size)
    curves = random_curves(keys[rectangles:], num_points)  # inlined: the bank is one program
    if rectangles == 0:
        return curves
    boxes = jax.vmap(trajectories.random_rectangle, in_axes=(0, None))(keys[:rectangles], num_points)
    return jnp.concatenate([boxes, curves])


def curve_bank(size: int, seed: int, num_points: int, polygon_share: float = 0.0) -> Array:
    """(size, num_points, 2) float32 training curves from key `seed`, drawn once: the first
    round(polygon_share x size) are random rectangles (`trajectories.random_rectangle`), the rest
    random curves of eqs. (4.6)-(4.8). Curve i comes from the i-th key either way, so from index
    round(polygon_share x size) on the bank is the one without rectangles."""
    return _curve_bank(size, seed, num_points, round(polygon_share * size))


@functools.lru_cache(maxsize=4)
def _curve_bank(size: int, seed: int, num_points: int, rectangles: int) -> Array:
    return _run_now(_bank_program, size, seed, num_points, rectangles)


@functools.lru_cache(maxsize=8)
def classic_curve(name: str, num_points: int) -> np.ndarray:
    """(num_points, 2) float32 classic curve of Table 2, computed once: a constant of the program,
    not recomputed at every (auto-)reset."""
    return jax.device_get(_run_now(trajectories.classic_curves, num_points)[name])


def _physics_dtype_name() -> str:
    return jnp.dtype(jax.dtypes.canonicalize_dtype(jnp.float64)).name


@pytree_dataclass
class SphericalInfo:
    curve: Array  # (curve_points, 2) float32, the desired curve, m
    segment: Array  # () int32, the curve segment the robot is on (tracked forward)
    advanced: Array  # () int32, segments advanced since the start (points passed)
    steps: Array  # () int32, actions taken in this episode
    deviation_sum: Array  # () float32, sum of h_e over the steps (eq. 5.1's numerator)
    length_m: Array  # () float32, length travelled by the shell centre, m
    position: Array  # (2,) float32, the shell centre's (x, y) after the last step, m


def _point_velocity(data: mjx.Data, body: int) -> Array:
    """World linear velocity (3,) of `body`'s frame origin (cvel is about the tree's COM)."""
    angular, linear = data.cvel[body, :3], data.cvel[body, 3:]
    return linear + jnp.cross(angular, data.xpos[body] - data.subtree_com[SHELL])


def heading(data: mjx.Data) -> Array:
    """() yaw of the fork's x axis (the wheel's rolling direction) in the floor plane, rad."""
    x_axis = data.xmat[FORK][:, 0]
    return jnp.arctan2(x_axis[1], x_axis[0])


def observe(data: mjx.Data, points: Array) -> Array:
    """The (36 + 2n,) observation of the module docstring; points (n, 2) world (x, y), m."""
    yaw = heading(data)
    cos, sin = jnp.cos(yaw), jnp.sin(yaw)
    relative = points - data.xpos[SHELL, :2]
    local = jnp.stack([cos * relative[:, 0] + sin * relative[:, 1], -sin * relative[:, 0] + cos * relative[:, 1]], -1)
    shell_velocity = _point_velocity(data, SHELL)
    parts = [_point_velocity(data, WHEEL), _point_velocity(data, PLATFORM), shell_velocity,
             data.cvel[WHEEL, :3], data.cvel[PLATFORM, :3], data.cvel[SHELL, :3],
             data.xmat[WHEEL].reshape(-1), data.xmat[PLATFORM].reshape(-1), local.reshape(-1)]
    return jnp.concatenate(parts).astype(jnp.float32)


def reward_eq_4_3(deviation: Array, along_speed: Array, speed: Array, config: SphericalConfig) -> Array:
    """Eqs. (4.3)-(4.5) as read in the module docstring. All () float32; speeds in m/s."""
    progress = jnp.cbrt(jnp.clip(along_speed / config.speed_scale, 0.0, 1.0)) - 1.0
    heading_term = jnp.where(along_speed >= 0, config.speed_weight * progress, -20.0)
    distance_term = jnp.where(deviation < config.band_m, 10.0, 1.0 / (4.0 * jnp.maximum(deviation, 1e-6)) - 15.0)
    lost = (deviation >= config.lose_distance_m) | (speed < config.min_speed)
    return jnp.where(lost, -15.0, distance_term + heading_term)


@dataclasses.dataclass(frozen=True)
class Spherical:
    """Curve following with the spherical robot; see the module docstring for the spec."""

    config: SphericalConfig = SphericalConfig()

    @property
    def spec(self) -> EnvSpec:
        obs_dim = obs_features(self.config.num_points)
        return EnvSpec(obs_shape=(obs_dim,), action=Box(low=(-1.0, 0.0), high=(1.0, 1.0)),
                       max_steps=self.config.max_steps)

    @property
    def model(self) -> mjx.Model:
        return _mjx_model(self.config, _physics_dtype_name())

    def draw_curve(self, key: Key) -> Array:
        """(curve_points, 2) float32: a random curve, or the config's classic one."""
        c = self.config
        if c.curve == "random" and c.curve_bank > 0:
            bank = curve_bank(c.curve_bank, c.curve_seed, c.curve_points, c.polygon_share)
            return bank[jax.random.randint(key, (), 0, c.curve_bank)]
        if c.curve == "random":
            return trajectories.random_curve(key, c.curve_points)
        return jnp.asarray(classic_curve(c.curve, c.curve_points))

    def place(self, curve: Array, index: Array) -> tuple[mjx.Data, Array]:
        """The robot at rest on point `index` of `curve`, heading to the next one. -> (data, segment);
        data has the poses and velocities of the placed state, not its contacts or forces."""
        index = jnp.asarray(index, jnp.int32)
        position = curve[index]
        ahead = curve[jnp.mod(index + 1, curve.shape[0])] - position
        yaw = jnp.arctan2(ahead[1], ahead[0])
        data = mjx.make_data(self.model)
        dtype = data.qpos.dtype
        # The shell sinks 0.5 mm into the floor under its weight (soft contact): start there.
        shell = jnp.concatenate([position, jnp.asarray([SHELL_RADIUS_M - 0.0005])])
        quat = jnp.stack([jnp.cos(yaw / 2), 0.0 * yaw, 0.0 * yaw, jnp.sin(yaw / 2)])
        qpos = data.qpos.at[0:3].set(shell.astype(dtype)).at[3:7].set(quat.astype(dtype))
        # Only what `observe` reads (poses, subtree COMs, body velocities): the next mjx.step runs
        # its own full forward pass and its solver warm-starts from qacc_warmstart, which a forward
        # pass leaves at make_data's zeros, so it steps exactly as after mjx.forward, and a reset
        # traces and compiles no collision or constraint solve (about 5 s each on a 2-core CPU).
        data = data.replace(qpos=qpos)
        for stage in (mjx.kinematics, mjx.com_pos, mjx.com_vel):
            data = stage(self.model, data)
        return data, index.astype(jnp.int32)

    def reset(self, key: Key) -> State:
        """A curve of `draw_curve`, the robot at rest on a random point of it. Per-example."""
        key_curve, key_start = jax.random.split(key)
        return self.start_on(self.draw_curve(key_curve), key_start)

    def start_on(self, curve: Array, key: Key, index: Array | None = None) -> State:
        """The episode's first State on a given (curve_points, 2) curve, at point `index` (() int32),
        or at a point drawn from `key` (Algorithm 1, line 5)."""
        key_start, key_next = jax.random.split(key)
        if index is None:
            index = jax.random.randint(key_start, (), 0, curve.shape[0])
        data, segment = self.place(curve, index)
        points = trajectories.points_ahead(curve, segment, self.config.num_points)
        obs = observe(data, points)
        zero = jnp.zeros((), jnp.float32)
        info = SphericalInfo(curve=curve, segment=segment, advanced=jnp.zeros((), jnp.int32),
                             steps=jnp.zeros((), jnp.int32), deviation_sum=zero, length_m=zero,
                             position=data.xpos[SHELL, :2].astype(jnp.float32))
        return start_state(obs, data, info, self._metrics(info, zero, zero), key_next)

    def _metrics(self, info: SphericalInfo, deviation: Array, success: Array) -> dict:
        c = self.config
        desired = trajectories.curve_length(info.curve)
        steps = jnp.maximum(info.steps, 1).astype(jnp.float32)
        passed = trajectories.passed_points(info.advanced, c.curve_points)
        return {
            "success": success,
            "deviation_m": deviation,
            "error": trajectories.path_error(info.deviation_sum, steps, desired),
            "path_pct": trajectories.path_percent(passed, c.curve_points),
            "length_m": info.length_m,
            "desired_length_m": desired,
        }

    def step(self, state: State, action: Array) -> State:
        """Apply the motor commands for `substeps` physics steps. action: (2,). Per-example."""
        c = self.config
        model = self.model
        data = state.physics
        action = jnp.reshape(action, (2,))
        fork_now = data.ctrl[0]
        fork = fork_now + jnp.clip(jnp.clip(action[0], -1.0, 1.0) - fork_now, -c.fork_slew, c.fork_slew)
        ctrl = jnp.stack([fork, jnp.clip(action[1], 0.0, 1.0)]).astype(data.ctrl.dtype)

        def physics_step(_, d):
            stepped = mjx.step(model, d)
            return jax.tree.map(lambda new, old: new.astype(old.dtype), stepped, d)

        data = jax.lax.fori_loop(0, c.substeps, physics_step, data.replace(ctrl=ctrl))
        info = state.info
        position = data.xpos[SHELL, :2].astype(jnp.float32)
        segment, deviation = trajectories.track(info.curve, position, info.segment, c.track_window)
        segment = segment.astype(jnp.int32)
        advanced = info.advanced + trajectories.segments_advanced(
            info.segment, segment, deviation, c.curve_points, c.lose_distance_m)
        points = trajectories.points_ahead(info.curve, segment, c.num_points)
        obs = observe(data, points)
        finite = jnp.all(jnp.isfinite(obs))

        velocity = _point_velocity(data, PLATFORM)[:2].astype(jnp.float32)
        speed = jnp.linalg.norm(velocity)
        start = info.curve[segment]
        direction = info.curve[jnp.mod(segment + 1, c.curve_points)] - start
        along_speed = jnp.dot(velocity, direction) / jnp.maximum(jnp.linalg.norm(direction), 1e-9)
        reward = reward_eq_4_3(deviation, along_speed, speed, c)

        lost = (deviation >= c.lose_distance_m) | ~finite
        lapped = (advanced >= c.curve_points) & ~lost
        steps = info.steps + 1
        info = SphericalInfo(curve=info.curve, segment=segment, advanced=advanced, steps=steps,
                             deviation_sum=info.deviation_sum + deviation,
                             length_m=info.length_m + jnp.linalg.norm(position - info.position),
                             position=position)
        obs = jnp.where(finite, obs, 0.0)
        reward = jnp.where(finite, reward, -15.0)
        return dataclasses.replace(
            state,
            obs=obs,
            reward=reward.astype(jnp.float32),
            terminated=lost | lapped,
            truncated=steps >= c.max_steps,
            final_obs=obs,
            physics=data,
            info=info,
            metrics=self._metrics(info, deviation, lapped.astype(jnp.float32)),
        )


def stanley_policy(obs: Array, heading_gain: float = 0.5, offset_gain: float = 5.0, wheel: float = 0.3) -> Array:
    """A hand-written path follower (Stanley-like), the baseline a learned policy must beat.

    From the first two observed curve points p0, p1 (heading frame): the heading error to the
    curve's direction p1 - p0, rad, and the curve's signed lateral offset, m (> 0 to the left);
    the fork command is heading_gain * error + offset_gain * offset, clipped to [-1, 1], at a
    constant wheel command. The fork motor's back-EMF makes its torque a turning rate, so this is
    a proportional heading loop. obs: (36 + 2n,) -> action (2,) float32.
    """
    p0, p1 = obs[36:38], obs[38:40]
    tangent = (p1 - p0) / jnp.maximum(jnp.linalg.norm(p1 - p0), 1e-9)
    heading_error = jnp.arctan2(tangent[1], tangent[0])
    offset = tangent[0] * p0[1] - tangent[1] * p0[0]
    fork = jnp.clip(heading_gain * heading_error + offset_gain * offset, -1.0, 1.0)
    return jnp.stack([fork, jnp.asarray(wheel, obs.dtype)]).astype(jnp.float32)
