"""The MJX balancer: model and course, MJX against MuJoCo C, passive and PD-controlled behaviour,
and the env's layout, reward, termination and discrete actions under vmap and jit.

Compiled functions are shared through module-scoped fixtures (MJX compiles are the dearest part
of the module): one float64 scan of raw `mjx.step` (model as an argument, so the passive model
reuses it) and one float32 vmapped env rollout of N = 4 (`ENV_CONFIG`) with a PD policy whose
gains are per-env arrays.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

import envs_mjx
from envs_mjx.balancer import (
    COURSE,
    DISCRETE_ACCELS,
    PITCH,
    ROOT_X,
    ROOT_Z,
    WHEEL_LEFT,
    WHEEL_RADIUS_M,
    WHEEL_RIGHT,
    Balancer,
    BalancerConfig,
    BalancerDiscrete,
    course_vertices,
    flag_x_m,
    load_model,
    lying_tail,
    reward_eq_3_1,
    step_reward,
)

CONFIG = BalancerConfig()
# The rollout's env: the default terminal terms plus the lying tail, so one compile checks all three;
# undiscounted, so that the tail (steps left x the lying reward) shows a step miscounted.
ENV_CONFIG = dataclasses.replace(CONFIG, lying_discount=1.0)
NUM_ENVS = 4
ROLLOUT_STEPS = 150  # 3 s at 50 Hz
# PD gains per env: (K rad^-1 m/s^2, D s m/s^2/rad, C rad/(m/s), v_ref m/s, open-loop a m/s^2).
# a = clip(K (theta - clip(C (v_ref - v), +-0.35)) + D dtheta + open, +-4).
PD_BALANCE = (30.0, 4.0, 0.5, 0.3, 0.0)
PD_GAINS = np.asarray(
    [
        PD_BALANCE,
        (30.0, 4.0, 0.5, 0.0, 0.0),  # balance in place
        (0.0, 0.0, 0.0, 0.0, 4.0),  # full forward acceleration: the body falls backwards
        (0.0, 0.0, 0.0, 0.0, 0.0),  # hold the wheels: falls over from its reset angle
    ],
    np.float32,
)


def pd_accel(obs: np.ndarray, gains) -> float:
    """The PD command of PD_GAINS rows, numpy float64; mirrors `_pd_policy`."""
    k, d, c, v_ref, open_loop = gains
    theta_ref = np.clip(c * (v_ref - obs[3]), -0.35, 0.35)
    return float(np.clip(k * (obs[0] - theta_ref) + d * obs[1] + open_loop, -4.0, 4.0))


def _pd_policy(obs, gains):
    k, d, c, v_ref, open_loop = gains[0], gains[1], gains[2], gains[3], gains[4]
    theta_ref = jnp.clip(c * (v_ref - obs[3]), -0.35, 0.35)
    return jnp.clip(k * (obs[0] - theta_ref) + d * obs[1] + open_loop, -4.0, 4.0)[None]


def c_observe(data: mujoco.MjData) -> np.ndarray:
    """The env's observation from C data on the start flat (ds/dx = 1), float64."""
    wheel = 0.5 * (data.qvel[WHEEL_LEFT] + data.qvel[WHEEL_RIGHT])
    return np.array([data.qpos[PITCH], data.qvel[PITCH], wheel, data.qvel[ROOT_X], data.qpos[ROOT_X]])


def c_env_step(model: mujoco.MjModel, data: mujoco.MjData, accel: float) -> None:
    """One env action in MuJoCo C, the same target ramp as `Balancer.step`."""
    ramp = accel / WHEEL_RADIUS_M * CONFIG.timestep_s
    for _ in range(CONFIG.substeps):
        data.ctrl[:] = np.clip(data.ctrl + ramp, -CONFIG.max_wheel_speed_rad_s, CONFIG.max_wheel_speed_rad_s)
        mujoco.mj_step(model, data)


@pytest.fixture(scope="module")
def c_model():
    return load_model(CONFIG)


@pytest.fixture(scope="module")
def scan_x64():
    """jit(scan(mjx.step)) in float64 over a (T, 2) ctrl sequence; returns qpos (T, 5)."""

    def run(model, data, ctrls):
        def body(d, ctrl):
            # put_data gives int32 contact indices, mjx.step int64 under x64: keep the carry's.
            stepped = mjx.step(model, d.replace(ctrl=ctrl))
            return jax.tree.map(lambda new, old: new.astype(old.dtype), stepped, d), stepped.qpos

        return jax.lax.scan(body, data, ctrls)[1]

    return jax.jit(run)


@pytest.fixture(scope="module")
def env():
    return Balancer(ENV_CONFIG)


@pytest.fixture(scope="module")
def reset_batch(env):
    return jax.jit(jax.vmap(env.reset))


@pytest.fixture(scope="module")
def rollout_fn(env):
    """jit: (start State of N = 4, gains (4, 5)) -> per-step records of ROLLOUT_STEPS actions,
    float32, no auto-reset."""

    def run(start, gains):
        def body(state, _):
            action = jax.vmap(_pd_policy)(state.obs, gains)
            state = jax.vmap(env.step)(state, action)
            record = dict(
                obs=state.obs,
                action=action,
                reward=state.reward,
                terminated=state.terminated,
                truncated=state.truncated,
                fell=state.metrics["fell"],
                success=state.metrics["success"],
                qpos=state.physics.qpos,
                qvel=state.physics.qvel,
            )
            return state, record

        return jax.lax.scan(body, start, None, length=ROLLOUT_STEPS)[1]

    return jax.jit(run)


@pytest.fixture(scope="module")
def rollout(reset_batch, rollout_fn):
    """The envs from key 0 under PD_GAINS: (start State, records as numpy)."""
    start = reset_batch(jax.random.split(jax.random.key(0), NUM_ENVS))
    return start, jax.tree.map(np.asarray, rollout_fn(start, jnp.asarray(PD_GAINS)))


def test_terrain_boxes_lie_on_the_course_polyline(c_model):
    vertices = course_vertices()
    assert vertices[2] == pytest.approx((2.0 + 2.0 * math.cos(math.radians(20)), -2.0 * math.sin(math.radians(20))))
    for i, (length_m, _) in enumerate(COURSE):
        geom = c_model.geom(i)
        half = c_model.geom_size[i]
        quat = c_model.geom_quat[i]
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, quat)
        rot = rot.reshape(3, 3)
        top = c_model.geom_pos[i] + rot @ np.array([0.0, 0.0, half[2]])
        ends = [top + rot @ np.array([sign * half[0], 0.0, 0.0]) for sign in (-1.0, 1.0)]
        assert 2 * half[0] == pytest.approx(length_m), geom.name
        np.testing.assert_allclose([ends[0][[0, 2]], ends[1][[0, 2]]], vertices[i : i + 2], atol=2e-6)


def test_only_wheel_terrain_pairs_collide(c_model):
    geom_type = {i: c_model.geom_type[i] for i in range(c_model.ngeom)}
    pairs = []
    for a in range(c_model.ngeom):
        for b in range(a + 1, c_model.ngeom):
            if (c_model.geom_contype[a] & c_model.geom_conaffinity[b]) or (
                c_model.geom_contype[b] & c_model.geom_conaffinity[a]
            ):
                pairs.append(sorted((int(geom_type[a]), int(geom_type[b]))))
    assert len(pairs) == 2 * len(COURSE)
    box, sphere = int(mujoco.mjtGeom.mjGEOM_BOX), int(mujoco.mjtGeom.mjGEOM_SPHERE)
    assert all(p == sorted((box, sphere)) for p in pairs)
    assert c_model.opt.solver == mujoco.mjtSolver.mjSOL_NEWTON and c_model.opt.iterations == 4
    assert c_model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    np.testing.assert_allclose(c_model.body_mass[1:], [0.9, 0.4, 0.4])
    joints = [c_model.joint(i).name for i in range(c_model.njnt)]
    assert joints == ["root_x", "root_z", "pitch", "wheel_left", "wheel_right"]  # the qpos slots used


def test_mjx_matches_mujoco_c_in_float64(c_model, scan_x64):
    """400 steps (2 s) from a state of a C PD run at 4 s, crossing the kink into the down slope.

    The notes (mjx-physics.md 2.2) measured float64 MJX within 1e-13 m of C for 4 s of this
    course, so 1e-8 leaves round-off room and still catches any modelling difference."""
    data = mujoco.MjData(c_model)
    data.qpos[PITCH] = 0.03
    gains = (30.0, 4.0, 0.5, 0.8, 0.0)
    while data.qpos[ROOT_X] < 1.6:
        c_env_step(c_model, data, pd_accel(c_observe(data), gains))
    assert data.time < 4.0 and abs(data.qpos[PITCH]) < 0.3
    start = mujoco.MjData(c_model)
    start.qpos[:], start.qvel[:], start.ctrl[:] = data.qpos, data.qvel, data.ctrl
    start.qacc_warmstart[:] = data.qacc_warmstart
    mujoco.mj_forward(c_model, start)
    ctrls, qpos_c = [], []
    for _ in range(100):  # closed loop in C, then the same controls replayed in MJX
        before = data.ctrl.copy()
        c_env_step(c_model, data, pd_accel(c_observe(data), gains))
        ramp = (data.ctrl - before) / CONFIG.substeps
        ctrls += [before + ramp * (j + 1) for j in range(CONFIG.substeps)]
    check = mujoco.MjData(c_model)
    check.qpos[:], check.qvel[:], check.ctrl[:] = start.qpos, start.qvel, start.ctrl
    check.qacc_warmstart[:] = start.qacc_warmstart
    for ctrl in ctrls:
        check.ctrl[:] = ctrl
        mujoco.mj_step(c_model, check)
        qpos_c.append(check.qpos.copy())
    qpos_c = np.asarray(qpos_c)
    assert qpos_c[-1, ROOT_X] > 2.2 and qpos_c[-1, ROOT_Z] < -0.05  # on the down slope
    with jax.enable_x64(True):
        model = mjx.put_model(c_model)
        qpos_mjx = np.asarray(scan_x64(model, mjx.put_data(c_model, start), jnp.asarray(np.asarray(ctrls))))
    deviation = np.abs(qpos_mjx - qpos_c).max()
    print(f"MJX float64 vs C, 400 steps: max |qpos| deviation {deviation:.2e}")
    assert deviation < 1e-8


def test_passive_robot_rolls_down_the_slope(scan_x64):
    """Zero servo gain (no wheel torque), upright on the 20 deg slope at rest, 0.5 s."""
    passive = load_model(BalancerConfig(servo_kv=0.0))
    data = mujoco.MjData(passive)
    slope = math.radians(20.0)
    contact_x = 2.6
    data.qpos[ROOT_X] = contact_x + WHEEL_RADIUS_M * math.sin(slope)
    data.qpos[ROOT_Z] = -(contact_x - 2.0) * math.tan(slope) + WHEEL_RADIUS_M * math.cos(slope) - WHEEL_RADIUS_M
    mujoco.mj_forward(passive, data)
    with jax.enable_x64(True):
        # 400 zero controls, the shape of the MuJoCo C comparison's (one compiled scan); the first 100 read.
        qpos = np.asarray(scan_x64(mjx.put_model(passive), mjx.put_data(passive, data), jnp.zeros((400, 2))))[:100]
    travel = qpos[:, ROOT_X] - data.qpos[ROOT_X]
    drop = data.qpos[ROOT_Z] - qpos[:, ROOT_Z]
    assert np.all(np.diff(travel[5:]) > 0)
    np.testing.assert_allclose(drop[-1], travel[-1] * math.tan(slope), rtol=0.02)  # follows the slope
    along = travel[-1] / math.cos(slope)
    accel = 2 * along / 0.5**2
    # Rigid cart on rolling disks: g sin 20 M / (M + 2 I / r^2) = 3.36 * 1.7 / 2.1 = 2.72 m/s^2.
    # The body only starts to tip in 0.5 s (later it pushes the axle on: the notes saw 3.78 once
    # it falls), so the mean acceleration is near the rigid value.
    total_kg, wheel_inertia = 1.7, 0.002
    rigid = 9.81 * math.sin(slope) * total_kg / (total_kg + 2 * wheel_inertia / WHEEL_RADIUS_M**2)
    print(f"passive mean acceleration down the slope {accel:.3f} m/s^2, rigid cart {rigid:.3f}")
    assert accel == pytest.approx(rigid, rel=0.15)
    wheel_turn = qpos[-1, WHEEL_LEFT] + qpos[-1, PITCH]  # world-frame wheel rotation, rad
    assert wheel_turn * WHEEL_RADIUS_M == pytest.approx(along, rel=0.03)  # rolls, no slip


def test_reset_and_step_shapes_and_observation_layout(rollout):
    start, trace = rollout
    assert start.obs.shape == (NUM_ENVS, 5) and start.obs.dtype == jnp.float32
    assert np.all(np.abs(np.asarray(start.obs[:, 0])) <= CONFIG.reset_pitch_rad)
    np.testing.assert_allclose(np.asarray(start.obs[:, 1:]), 0.0, atol=1e-6)
    assert trace["obs"].shape == (ROLLOUT_STEPS, NUM_ENVS, 5) and trace["obs"].dtype == np.float32
    assert trace["reward"].shape == (ROLLOUT_STEPS, NUM_ENVS) and trace["terminated"].dtype == bool
    obs, qpos, qvel = trace["obs"][:, 0], trace["qpos"][:, 0], trace["qvel"][:, 0]
    on_flat = qpos[:, ROOT_X] < 1.9  # ds/dx = 1 and s = x there
    assert on_flat.all()
    np.testing.assert_allclose(obs[:, 0], qpos[:, PITCH], atol=1e-6)
    np.testing.assert_allclose(obs[:, 1], qvel[:, PITCH], atol=1e-6)
    np.testing.assert_allclose(obs[:, 2], 0.5 * (qvel[:, WHEEL_LEFT] + qvel[:, WHEEL_RIGHT]), atol=1e-5)
    np.testing.assert_allclose(obs[:, 3], qvel[:, ROOT_X], atol=1e-6)
    np.testing.assert_allclose(obs[:, 4], qpos[:, ROOT_X], atol=1e-6)


def test_reward_is_eq_3_1_plus_the_terminal_terms(rollout):
    _, trace = rollout
    # Up to each env's first termination: a fallen body spins on and exp() overflows float32.
    ended = np.cumsum(np.cumsum(trace["terminated"], axis=0), axis=0) > 1
    obs = trace["obs"].astype(np.float64)
    x_backward_lean, y_distance, z_speed = -obs[..., 0], obs[..., 4], obs[..., 3]
    expected = -(np.exp(2 * (x_backward_lean + 0.05) ** 2) + 1) + 2 * y_distance + 4 * z_speed
    expected += -CONFIG.fall_penalty * trace["fell"] + CONFIG.flag_bonus * trace["success"]
    # The lying tail on the falling step: the body lies on the side it fell for the steps left.
    assert ENV_CONFIG.lying_discount == 1.0
    lying_x = np.where(obs[..., 0] >= 0, -np.pi / 2, np.pi / 2)
    per_step = -(np.exp(2 * (lying_x + 0.05) ** 2) + 1) + 2 * y_distance
    steps_left = CONFIG.max_steps - np.arange(1, ROLLOUT_STEPS + 1)[:, None]
    expected += trace["fell"] * per_step * steps_left
    assert (~ended).sum() > 2 * ROLLOUT_STEPS and trace["fell"][~ended].sum() == 2  # envs 2 and 3
    np.testing.assert_allclose(trace["reward"][~ended], expected[~ended], rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("lean, lying_x", [(0.9, -math.pi / 2), (-0.9, math.pi / 2)])
def test_lying_tail_sums_eq_3_1_of_the_body_lying_on_the_side_it_fell(lean, lying_x):
    distance = 4.0
    obs = jnp.asarray([lean, 0.3, 1.0, 0.5, distance], jnp.float32)
    per_step = -(math.exp(2 * (lying_x + 0.05) ** 2) + 1) + 2 * distance  # X = lying_x, Y, Z = 0
    for steps_left, discount in ((0, 0.99), (1, 0.99), (1400, 0.99), (1499, 0.9999), (7, 1.0), (30, 0.5)):
        expected = sum(discount**i * per_step for i in range(1, steps_left + 1))
        got = float(lying_tail(obs, jnp.asarray(steps_left, jnp.int32), discount))
        assert got == pytest.approx(expected, rel=1e-5, abs=1e-6)


def test_step_reward_adds_the_lying_tail_only_to_a_fall_or_backing_off_and_only_when_asked():
    lying = dataclasses.replace(CONFIG, fall_penalty=0.0, flag_bonus=0.0, lying_discount=0.99)
    obs = jnp.asarray([0.9, 0.0, 0.0, 0.2, 1.5], jnp.float32)
    steps = jnp.asarray(100, jnp.int32)
    tail = float(lying_tail(obs, jnp.asarray(CONFIG.max_steps - 100, jnp.int32), 0.99))
    base = float(reward_eq_3_1(obs))
    yes, no = jnp.asarray(True), jnp.asarray(False)

    def reward(config, fell=no, reached=no, backed_off=no, finite=yes):
        return float(step_reward(config, obs, finite, fell, reached, backed_off, steps))

    assert tail < -5000
    assert reward(lying) == pytest.approx(base)
    assert reward(lying, fell=yes) == pytest.approx(base + tail, rel=1e-6)
    assert reward(lying, backed_off=yes) == pytest.approx(base + tail, rel=1e-6)
    assert reward(lying, reached=yes) == pytest.approx(base)
    assert reward(CONFIG, fell=yes) == pytest.approx(base - CONFIG.fall_penalty)
    assert reward(CONFIG, reached=yes) == pytest.approx(base + CONFIG.flag_bonus)
    zeros = jnp.zeros(5, jnp.float32)  # what `step` observes where the state is not finite
    zeros_tail = float(lying_tail(zeros, jnp.asarray(CONFIG.max_steps - 100, jnp.int32), 0.99))
    assert zeros_tail == pytest.approx(-103.068 * 0.99 * (1 - 0.99**1400) / 0.01, rel=1e-4)  # lying forward at 0 m
    assert float(step_reward(lying, zeros, no, yes, no, no, steps)) == pytest.approx(zeros_tail, rel=1e-6)
    last = float(step_reward(lying, obs, yes, yes, no, no, jnp.asarray(CONFIG.max_steps, jnp.int32)))
    assert last == pytest.approx(base)  # no step left to lie in


def test_pd_controller_balances_on_the_flat_and_matches_c(rollout, c_model):
    """Env 0 (float32 MJX through env.step) against the same closed loop in MuJoCo C.

    Closed loop, the stable controller damps the float32 round-off instead of amplifying it, so
    the two stay within 1e-3 (m, rad) over 600 physics steps; open loop they would part as the
    upright is unstable (notes 2.2)."""
    start, trace = rollout
    for env_index in (0, 1):
        assert not trace["terminated"][:, env_index].any()
        assert np.abs(trace["obs"][:, env_index, 0]).max() < 0.3  # the start-up lean peaks at 0.22
        assert np.abs(trace["obs"][-25:, env_index, 0]).max() < 0.05
    assert trace["obs"][-1, 0, 4] > 0.4  # drove forward at about v_ref = 0.3 m/s
    assert abs(trace["obs"][-1, 1, 4]) < 0.3  # held its place
    data = mujoco.MjData(c_model)
    data.qpos[PITCH] = float(start.obs[0, 0])
    mujoco.mj_forward(c_model, data)
    qpos_c = []
    for _ in range(ROLLOUT_STEPS):
        c_env_step(c_model, data, pd_accel(c_observe(data), PD_BALANCE))
        qpos_c.append(data.qpos.copy())
    deviation = np.abs(np.asarray(qpos_c) - trace["qpos"][:, 0]).max()
    print(f"MJX float32 env vs C closed loop, {ROLLOUT_STEPS} actions: max |qpos| deviation {deviation:.2e}")
    assert deviation < 1e-3


def test_forced_fall_terminates(rollout):
    _, trace = rollout
    for env_index in (2, 3):
        terminated = trace["terminated"][:, env_index]
        assert terminated.any()
        first = int(np.argmax(terminated))
        assert trace["fell"][first, env_index] == 1.0 and trace["success"][first, env_index] == 0.0
        assert abs(trace["obs"][first, env_index, 0]) > math.radians(CONFIG.fall_angle_deg)
        assert np.all(np.abs(trace["obs"][:first, env_index, 0]) <= math.radians(CONFIG.fall_angle_deg))
    assert trace["obs"][int(np.argmax(trace["terminated"][:, 2])), 2, 0] < 0  # fell backwards
    assert not trace["truncated"].any()


def test_discrete_actions_map_onto_the_continuous_command():
    discrete = envs_mjx.make("balancer_discrete")
    assert isinstance(discrete, BalancerDiscrete) and isinstance(envs_mjx.make("balancer"), Balancer)
    assert discrete.spec.action.n == 21
    expected = [-4.0 + 0.4 * i for i in range(21)]
    np.testing.assert_allclose(DISCRETE_ACCELS, expected, atol=1e-12)
    commands = [float(discrete.command(jnp.asarray(i, jnp.int32))) for i in range(21)]
    np.testing.assert_allclose(commands, expected, atol=1e-6)
    assert float(discrete.command(jnp.asarray(30, jnp.int32))) == pytest.approx(4.0)
    continuous = Balancer(CONFIG)
    assert continuous.spec.action.low == (-4.0,) and continuous.spec.action.high == (4.0,)
    assert [float(continuous.command(jnp.asarray([v]))) for v in (-7.0, 1.2, 9.0)] == pytest.approx([-4.0, 1.2, 4.0])


def test_reaching_the_flag_terminates_with_success(rollout, rollout_fn):
    """Env 0 placed on the up slope 5 cm before the flag at 1 m/s, wheels turning, balanced."""
    start, _ = rollout
    slope = math.radians(10.0)
    flag_x = flag_x_m(CONFIG.flag_distance_m)
    contact_x = flag_x - 0.05 * math.cos(slope)
    surface_z = course_vertices()[-2, 1] - (flag_x - contact_x) * math.tan(slope)
    data = start.physics
    qpos = data.qpos.at[0, ROOT_X].set(contact_x - WHEEL_RADIUS_M * math.sin(slope))
    qpos = qpos.at[0, ROOT_Z].set(surface_z + WHEEL_RADIUS_M * math.cos(slope) - WHEEL_RADIUS_M)
    qpos = qpos.at[0, PITCH].set(0.05)
    speed = 1.0
    qvel = data.qvel.at[0, ROOT_X].set(speed * math.cos(slope)).at[0, ROOT_Z].set(speed * math.sin(slope))
    spin = speed / WHEEL_RADIUS_M
    qvel = qvel.at[0, WHEEL_LEFT].set(spin).at[0, WHEEL_RIGHT].set(spin)
    ctrl = data.ctrl.at[0].set(spin)
    placed = dataclasses.replace(start, physics=data.replace(qpos=qpos, qvel=qvel, ctrl=ctrl))
    gains = jnp.asarray(PD_GAINS).at[0].set(jnp.asarray((30.0, 4.0, 0.5, 1.0, 0.0)))
    trace = jax.tree.map(np.asarray, rollout_fn(placed, gains))
    terminated = trace["terminated"][:, 0]
    assert terminated.any()
    first = int(np.argmax(terminated))
    assert first < 10
    assert trace["success"][first, 0] == 1.0 and trace["fell"][first, 0] == 0.0
    assert trace["obs"][first, 0, 4] >= CONFIG.flag_distance_m
    assert trace["reward"][first, 0] > CONFIG.flag_bonus > trace["reward"][:first, 0].max()
    assert np.all(trace["obs"][:first, 0, 4] < CONFIG.flag_distance_m)
    assert trace["obs"][0, 0, 3] == pytest.approx(speed, rel=0.1)  # along-course speed on the slope
    assert trace["success"][:, 1:].sum() == 0
