"""The MJX spherical robot: the gear-contact drive (no slip, straight rolling, turning sign), its
robustness to the timestep, MJX against MuJoCo C, and the curve-following env under vmap and jit.

MJX compiles once per module-scoped fixture: a float64 scan of raw `mjx.step` and one float32
vmapped env rollout of N = 6 under a pure-pursuit controller (one of them with scripted fork
commands at first, for the rate limit), which every env test reads.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

import envs_mjx
from envs_mjx import spherical, trajectories
from envs_mjx.spherical import (
    FORK,
    FORK_QPOS,
    INNER_RADIUS_M,
    PLATFORM,
    SHELL,
    WHEEL,
    WHEEL_QVEL,
    WHEEL_RADIUS_M,
    Spherical,
    SphericalConfig,
    load_model,
)

RATIO = WHEEL_RADIUS_M / INNER_RADIUS_M  # shell turns per wheel turn, relative to the fork
RHO = (INNER_RADIUS_M - WHEEL_RADIUS_M) / (1.0 + RATIO)  # hub radius at the contact point, m


def _relative_spin(model, data) -> np.ndarray:
    """Shell angular velocity relative to the fork, in the fork frame (3,), rad/s."""
    fork_rot = data.xmat[FORK].reshape(3, 3)
    return fork_rot.T @ (data.cvel[SHELL][:3] - data.cvel[FORK][:3])


def _heading_deg(data) -> float:
    return float(np.degrees(np.arctan2(data.qvel[1], data.qvel[0])))


def _drive(model, ctrl_of_time, seconds, record=None, settle_s=0.5):
    """MuJoCo C from rest, first `settle_s` with the motors off (the shell sinks 0.5 mm into the
    floor and the drive contact loads), then ctrl_of_time(t) -> (fork, wheel); returns the data."""
    data = mujoco.MjData(model)
    for _ in range(int(round(settle_s / model.opt.timestep))):
        mujoco.mj_step(model, data)
    for i in range(int(round(seconds / model.opt.timestep))):
        data.ctrl[:] = ctrl_of_time(i * model.opt.timestep)
        mujoco.mj_step(model, data)
        if record is not None:
            record(i * model.opt.timestep, data)
    return data


@pytest.fixture(scope="module")
def c_model():
    return load_model(SphericalConfig())


def test_two_contact_pairs_and_the_gear_geometry(c_model):
    pairs = []
    for a in range(c_model.ngeom):
        for b in range(a + 1, c_model.ngeom):
            if (c_model.geom_contype[a] & c_model.geom_conaffinity[b]) or (
                c_model.geom_contype[b] & c_model.geom_conaffinity[a]
            ):
                pairs.append({c_model.geom(a).name, c_model.geom(b).name})
    assert pairs == [{"floor", "shell"}, {"hub", "gear"}]
    hub, gear = c_model.geom_size[c_model.geom("hub").id][0], c_model.geom_size[c_model.geom("gear").id][0]
    overlap = 0.0005
    rho, r_gear = hub - overlap / 2, gear - overlap / 2  # the contact point sits mid-overlap
    wheel_depth = -c_model.body_pos[WHEEL][2]
    assert rho + r_gear == pytest.approx(INNER_RADIUS_M - WHEEL_RADIUS_M, abs=1e-7) == pytest.approx(wheel_depth)
    assert r_gear / rho == pytest.approx(RATIO, rel=1e-6)
    assert c_model.body_mass[1:].sum() == pytest.approx(2.05)
    joints = [c_model.joint(i).name for i in range(c_model.njnt)]
    assert joints == ["shell", "platform", "fork", "wheel"]  # the qpos / qvel slots spherical.py uses
    assert c_model.jnt_qposadr[2] == FORK_QPOS and c_model.jnt_dofadr[3] == WHEEL_QVEL


def test_constant_wheel_torque_rolls_straight_without_slip(c_model):
    """4 s at half wheel torque: straight along the fork's x with no lateral drift or spin about
    the fork's x axis; the shell's spin relative to the fork equals r / R_in times the wheel speed
    to 1e-3 once the acceleration has settled (t >= 2.5 s). While the motor accelerates the robot
    MuJoCo's soft friction creeps in proportion to the drive force (docs/spherical.md): bounded
    here at 5 mm/s at the contact (measured 3.9 mm/s in the first step of torque)."""
    creep, settled, lateral = [], [], []

    def record(t, data):
        spin = _relative_spin(c_model, data)
        wheel = data.qvel[WHEEL_QVEL]
        lateral.append(abs(spin[0]))
        creep.append(abs(spin[1] - RATIO * wheel) * RHO)
        if t >= 2.5:
            settled.append(abs(spin[1] / (RATIO * wheel) - 1.0))

    data = _drive(c_model, lambda t: (0.0, 0.5), 4.0, record)
    assert data.qpos[0] > 1.0  # rolled forward (+x, the fork's rolling direction at rest)
    assert abs(data.qpos[1]) < 1e-9 and max(lateral) < 1e-9
    assert max(settled) < 1e-3
    assert max(creep) < 0.005
    speed = np.hypot(*data.qvel[:2])
    # Rolling on the floor: shell speed = R_out times the shell's spin.
    assert speed == pytest.approx(spherical.SHELL_RADIUS_M * np.linalg.norm(data.cvel[SHELL][:3]), rel=1e-2)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_fork_torque_turns_the_robot_with_its_sign(c_model, sign):
    """Rolling, then a fork torque for 1 s: the heading turns the way the fork turns (a positive
    torque about the platform's +z is a left turn), by most of the fork's angle; the platform
    stays near level."""

    def ctrl(t):
        return (sign * 0.5 if 3.0 <= t < 4.0 else 0.0, 0.5)

    straight = _drive(c_model, lambda t: (0.0, 0.5), 3.0)
    data = _drive(c_model, ctrl, 6.0)
    turn = _heading_deg(data) - _heading_deg(straight)
    fork_deg = np.degrees(data.qpos[FORK_QPOS])
    assert np.sign(turn) == sign and 40.0 < abs(turn) < abs(fork_deg)
    platform_z = data.xmat[PLATFORM].reshape(3, 3)[:, 2]
    assert np.degrees(np.arccos(platform_z[2])) < 15.0


def test_results_do_not_change_materially_with_the_timestep():
    """The 6 s roll-and-turn at dt = 0.002 and 0.005: final positions within 1 cm and headings
    within 1 deg (measured 2 mm and 0.6 deg; the heading converges at first order in dt: 0.2 deg
    from 0.001 to 0.002, 1.0 deg from 0.005 to 0.01, which stays within 2 deg)."""

    def ctrl(t):
        return (0.5 if 3.0 <= t < 4.0 else 0.0, 0.5)

    finals = {}
    for dt in (0.002, 0.005, 0.01):
        model = load_model(dataclasses.replace(SphericalConfig(), timestep_s=dt))
        data = _drive(model, ctrl, 6.0)
        finals[dt] = (data.qpos[:2].copy(), _heading_deg(data))
    assert np.linalg.norm(finals[0.005][0] - finals[0.002][0]) < 0.01
    assert abs(finals[0.005][1] - finals[0.002][1]) < 1.0
    assert np.linalg.norm(finals[0.01][0] - finals[0.002][0]) < 0.02
    assert abs(finals[0.01][1] - finals[0.002][1]) < 2.0


def test_mjx_matches_mujoco_c_in_float64(c_model):
    """600 physics steps (3 s) from a rolling state, with the fork swinging both ways: float64 MJX
    follows C to 1e-8 in qpos (the same contact model and solver; only round-off differs)."""
    start = _drive(c_model, lambda t: (0.0, 0.6), 2.0)
    ctrls = np.asarray([(0.6 * np.sin(2.0 * np.pi * i / 300), 0.6) for i in range(600)])
    check = mujoco.MjData(c_model)
    check.qpos[:], check.qvel[:], check.qacc_warmstart[:] = start.qpos, start.qvel, start.qacc_warmstart
    mujoco.mj_forward(c_model, check)
    first = mujoco.MjData(c_model)
    first.qpos[:], first.qvel[:], first.qacc_warmstart[:] = check.qpos, check.qvel, check.qacc_warmstart
    mujoco.mj_forward(c_model, first)
    qpos_c = []
    for ctrl in ctrls:
        check.ctrl[:] = ctrl
        mujoco.mj_step(c_model, check)
        qpos_c.append(check.qpos.copy())
    qpos_c = np.asarray(qpos_c)
    assert np.ptp(qpos_c[:, 1]) > 0.05  # it did swerve

    def body(d, ctrl):
        stepped = mjx.step(model, d.replace(ctrl=ctrl))
        return jax.tree.map(lambda new, old: new.astype(old.dtype), stepped, d), stepped.qpos

    with jax.enable_x64(True):
        model = mjx.put_model(c_model)
        run = jax.jit(lambda d, c: jax.lax.scan(body, d, c)[1])
        qpos_mjx = np.asarray(run(mjx.put_data(c_model, first), jnp.asarray(ctrls)))
    deviation = np.abs(qpos_mjx - qpos_c).max()
    print(f"spherical MJX float64 vs C, 600 steps: max |qpos| deviation {deviation:.2e}")
    assert deviation < 1e-8


# ---- the curve-following env -------------------------------------------------------------------

ENV_CONFIG = SphericalConfig(curve_bank=8)
ROLLOUT_STEPS = 1200  # t_max, 60 s
# Per env: the curve, and the Stanley gains (heading, offset, wheel); env AWAY steers away, env
# SCRIPTED takes the fork commands of SCRIPTED_FORK (wheel 0) for its first actions, Stanley's after.
CURVE_NAMES = ("circle", "lemniscate", "rectangle", "random", "random", "circle")
GAINS = np.asarray([(0.5, 5.0, 0.3)] * 4 + [(0.0, -5.0, 0.5)] + [(0.5, 5.0, 0.3)], np.float32)
AWAY, SCRIPTED = 4, 5
SCRIPTED_FORK = (1.0, -1.0)  # full left, then full right


@pytest.fixture(scope="module")
def env():
    return Spherical(ENV_CONFIG)


@pytest.fixture(scope="module")
def rollout(env):
    """Stanley rollouts of 1200 steps on CURVE_NAMES (env SCRIPTED's first actions scripted),
    float32, envs frozen once ended: (start State, per-step records as numpy, final State as numpy)."""
    classic = trajectories.classic_curves()
    bank = spherical.curve_bank(ENV_CONFIG.curve_bank, ENV_CONFIG.curve_seed, ENV_CONFIG.curve_points)
    curves = jnp.stack([classic["circle"], classic["lemniscate"], classic["rectangle"], bank[0], bank[1],
                        classic["circle"]])
    scripted = jnp.asarray([(fork, 0.0) for fork in SCRIPTED_FORK], jnp.float32)

    def run(curves, keys, gains):
        start = jax.vmap(env.start_on)(curves, keys)

        def body(state, t):
            action = jax.vmap(lambda o, g: spherical.stanley_policy(o, g[0], g[1], g[2]))(state.obs, gains)
            script = scripted[jnp.minimum(t, len(SCRIPTED_FORK) - 1)]
            action = action.at[SCRIPTED].set(jnp.where(t < len(SCRIPTED_FORK), script, action[SCRIPTED]))
            stepped = jax.vmap(env.step)(state, action)
            ended = state.terminated | state.truncated
            stepped = jax.tree.map(
                lambda new, old: jnp.where(jnp.reshape(ended, ended.shape + (1,) * (new.ndim - 1)), old, new),
                stepped, state)
            record = dict(obs=stepped.obs, reward=stepped.reward, deviation=stepped.metrics["deviation_m"],
                          terminated=stepped.terminated, truncated=stepped.truncated, ended=ended,
                          fork_ctrl=stepped.physics.ctrl[:, 0])
            return stepped, record

        final, records = jax.lax.scan(body, start, jnp.arange(ROLLOUT_STEPS))
        return start, records, final

    keys = jax.random.split(jax.random.key(3), len(CURVE_NAMES))
    start, records, final = jax.jit(run)(curves, keys, jnp.asarray(GAINS))
    final = dataclasses.replace(final, key=None)  # keys do not convert to numpy
    return start, jax.tree.map(np.asarray, records), jax.tree.map(np.asarray, final)


def test_registry_spec_and_observation_layout(env, rollout):
    assert isinstance(envs_mjx.make("spherical"), Spherical)
    with pytest.raises(ValueError, match="curve"):
        SphericalConfig(curve="spiral")
    assert env.spec.obs_shape == (36 + 2 * 7,) and env.spec.action.low == (-1.0, 0.0)
    start, records, _ = rollout
    obs = records["obs"][40]  # 2 s in, all rolling
    np.testing.assert_allclose(obs[:, 3:6], obs[:, 6:9], atol=1e-6)  # v_p = v_s: pinned at the centre
    for block in (slice(18, 27), slice(27, 36)):  # orientation matrices are rotations
        mats = obs[:, block].reshape(-1, 3, 3)
        np.testing.assert_allclose(mats @ mats.transpose(0, 2, 1), np.broadcast_to(np.eye(3), mats.shape), atol=1e-5)
    first = np.asarray(start.obs)[:, 36:38]
    assert np.all(first[:, 0] > 0.06) and np.all(np.abs(first[:, 1]) < 1e-3)  # at rest, next point dead ahead
    assert np.all(np.abs(np.asarray(start.obs)[:, :18]) < 1e-6)  # at rest


def test_a_start_state_has_mujoco_c_poses_and_a_cold_solver(c_model, rollout):
    """A reset computes what `observe` reads (poses, subtree COMs, body velocities), not
    mjx.forward's contacts and solve: each matches MuJoCo C's mj_forward at the same qpos, and the
    solver's warm start is zero, as mjx.forward leaves it (the committed spherical policy's
    reproduction in tests/test_results.py covers the steps after it)."""
    start, _, _ = rollout
    physics = jax.tree.map(np.asarray, start.physics)
    for i in range(len(CURVE_NAMES)):
        data = mujoco.MjData(c_model)
        data.qpos[:] = physics.qpos[i]
        mujoco.mj_forward(c_model, data)
        np.testing.assert_allclose(physics.xpos[i], data.xpos, atol=1e-5)
        np.testing.assert_allclose(physics.xmat[i].reshape(-1, 9), data.xmat, atol=1e-5)
        np.testing.assert_allclose(physics.subtree_com[i], data.subtree_com, atol=1e-5)
        np.testing.assert_allclose(physics.cvel[i], data.cvel, atol=1e-6)
        assert not physics.qvel[i].any() and not physics.qacc_warmstart[i].any()


def test_the_hand_written_follower_laps_the_curves(rollout):
    """Stanley at wheel 0.3 completes a lap of the circle, the lemniscate and two random curves
    inside 1 cm-ish: success, %path 100, Error below the paper's Table 2 (0.003729 circle,
    0.004866 lemniscate) and Table 1 (0.0046-0.0055)."""
    _, records, final = rollout
    m = final.metrics
    print({name: (float(m["path_pct"][i]), float(m["error"][i]), int(final.info.steps[i]))
           for i, name in enumerate(CURVE_NAMES)})
    for i in (0, 1, 3):
        assert m["success"][i] == 1.0 and m["path_pct"][i] == 100.0, CURVE_NAMES[i]
        assert final.terminated[i] and not final.truncated[i]
    assert m["error"][0] < 0.003729 and m["error"][1] < 0.004866 and m["error"][3] < 0.0046
    # Error is eq. (5.1) from the running sums: mean deviation over the steps / l_d.
    steps = final.info.steps
    for i in range(4):
        live = ~records["ended"][:, i]
        assert live.sum() == steps[i]
        mean = records["deviation"][live, i].mean()
        assert m["error"][i] == pytest.approx(mean / m["desired_length_m"][i], rel=1e-4)
    assert m["length_m"][0] == pytest.approx(m["desired_length_m"][0], rel=0.05)


def test_leaving_the_curve_ends_the_episode_with_the_penalty(rollout):
    _, records, final = rollout
    i = AWAY  # steers away from the curve
    assert final.terminated[i] and final.metrics["success"][i] == 0.0
    last = np.flatnonzero(~records["ended"][:, i])[-1]
    assert records["deviation"][last, i] >= ENV_CONFIG.lose_distance_m
    assert records["reward"][last, i] == -15.0
    assert final.metrics["path_pct"][i] < 20.0


def test_a_polygon_share_puts_random_rectangles_first_in_the_bank():
    plain = np.asarray(spherical.curve_bank(8, 0, 100))
    mixed = np.asarray(spherical.curve_bank(8, 0, 100, 0.25))
    np.testing.assert_array_equal(mixed[2:], plain[2:])  # from index 2 on, the bank without rectangles
    keys = jax.random.split(jax.random.key(0), 8)[:2]
    np.testing.assert_allclose(mixed[:2], np.asarray(jax.vmap(trajectories.random_rectangle)(keys)), atol=1e-6)
    env = Spherical(SphericalConfig(curve_bank=8, polygon_share=0.25))
    draws = np.asarray(jax.jit(jax.vmap(env.draw_curve))(jax.random.split(jax.random.key(5), 64)))
    which = [int(np.flatnonzero(np.all(np.abs(mixed - d) < 1e-7, axis=(1, 2)))[0]) for d in draws]
    assert {0, 1} <= set(which)  # both rectangles are drawn, alongside random curves
    assert len(set(which) - {0, 1}) >= 4
    with pytest.raises(ValueError, match="polygon_share = 0.25 needs env.params.curve_bank > 0"):
        SphericalConfig(polygon_share=0.25)
    with pytest.raises(ValueError, match=r"polygon_share = 1.5: must be in \[0, 1\]"):
        SphericalConfig(curve_bank=8, polygon_share=1.5)
    assert SphericalConfig(curve="rectangle", polygon_share=0.25).polygon_share == 0.25  # no bank drawn


def test_the_bank_and_a_classic_curve_compile_as_one_program_each_also_inside_a_trace():
    """A reset under `jit` draws the bank while the program traces: it is still computed as one
    XLA program (`spherical._run_now`), not op by op under `ensure_compile_time_eval`, which
    compiled tens of small programs; and its curves are `random_curves`' bit for bit."""
    compiled = []

    def listener(event, duration, **kw):
        if event.endswith("backend_compile_duration"):
            compiled.append(kw.get("fun_name"))

    env = Spherical(SphericalConfig(curve_bank=3, curve_seed=11))
    key = jax.random.key(0)
    spherical._curve_bank.cache_clear()  # computed afresh below, however often this test runs
    spherical.classic_curve.cache_clear()
    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        jax.jit(env.draw_curve).lower(key)  # traced only: the bank is computed in it
        circle = spherical.classic_curve("circle", 37)
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)
    assert compiled == ["jit(_bank_program)", "jit(classic_curves)"]
    keys = jax.random.split(jax.random.key(11), 3)
    np.testing.assert_array_equal(np.asarray(spherical.curve_bank(3, 11, env.config.curve_points)),
                                  np.asarray(spherical.random_curves(keys, env.config.curve_points)))
    assert circle.shape == (37, 2)
    np.testing.assert_array_equal(circle, np.asarray(trajectories.classic_curves(37)["circle"]))


def test_reward_reading_of_eqs_4_3_to_4_5():
    c = SphericalConfig()
    full = c.speed_scale
    r = lambda h, d, v=0.3: float(spherical.reward_eq_4_3(jnp.float32(h), jnp.float32(d), jnp.float32(v), c))  # noqa: E731
    assert r(0.005, full) == pytest.approx(10.0)
    assert r(0.01, full) == pytest.approx(10.0)  # continuous at the band's edge
    assert r(0.05, full) == pytest.approx(1.0 / 0.2 - 15.0)
    assert r(0.05, full / 8) == pytest.approx(-10.0 + 10.0 * (0.5 - 1.0))
    assert r(0.005, -0.1) == pytest.approx(10.0 - 20.0)  # backwards along the curve
    assert r(0.1, full) == -15.0 and r(0.005, full, v=0.0) == -15.0
    assert r(0.02, full) > r(0.05, full) > r(0.09, full)  # monotone in the deviation
    assert r(0.005, 0.4) > r(0.005, 0.2) > r(0.005, 0.05)  # and in the progress along the curve


def test_fork_commands_are_rate_limited(rollout):
    """Env SCRIPTED, at rest on the circle, asked for a full left fork and then a full right one."""
    _, records, _ = rollout
    fork = records["fork_ctrl"][:, SCRIPTED]
    assert not records["ended"][:2, SCRIPTED].any()
    assert float(fork[0]) == pytest.approx(ENV_CONFIG.fork_slew)
    assert float(fork[1]) == pytest.approx(0.0, abs=1e-7)
