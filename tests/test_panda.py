"""Panda reaching task: DH forward kinematics against hand-checked poses, MuJoCo on an MJCF built
from the same DH table, and an independent product-of-exponentials model; then the env's
reset / step / auto-reset semantics and `vmap`.

Everything jitted is jitted once at module level and reused.
"""

from __future__ import annotations

import dataclasses
import pathlib

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from envs_mjx import panda
from envs_mjx.core import AutoReset, State
from envs_mjx.panda import PandaReach, ReachInfo, flange_transform, forward_kinematics

MJCF_PATH = pathlib.Path(__file__).resolve().parents[1] / "envs_mjx" / "assets" / "panda_kinematic.xml"

ENV = PandaReach()
WRAPPED = AutoReset(ENV)
OMEGA_RAD = float(np.deg2rad(ENV.config.omega_deg))
LIMIT_RAD = float(np.deg2rad(ENV.config.workspace_deg))
TOL_M = ENV.config.tolerance_m
TIMEOUT = ENV.config.timeout_steps

fk = jax.jit(forward_kinematics)
flange = jax.jit(flange_transform)
reset = jax.jit(ENV.reset)
step = jax.jit(ENV.step)
wrapped_reset = jax.jit(WRAPPED.reset)
wrapped_step = jax.jit(WRAPPED.step)
batched_reset = jax.jit(jax.vmap(ENV.reset))
batched_step = jax.jit(jax.vmap(ENV.step))
batched_wrapped_step = jax.jit(jax.vmap(WRAPPED.step))
batched_reset_from = jax.jit(jax.vmap(ENV.reset_from, in_axes=(None, 0)))
teacher = jax.jit(ENV.demonstration_policy())
# The batched resets below are of NUM_RESETS keys (the statistics) or NUM_ENVS (row by row checks):
# two compiled shapes.
NUM_RESETS = 2000

# A pose well inside the workspace, away from singularities; the flange is ~0.6 m from joint 2.
Q_MID = (0.3, -0.4, 0.2, -1.5, 0.1, 1.2)


def _q7(q6) -> np.ndarray:
    return np.concatenate([np.asarray(q6, np.float32), np.zeros(1, np.float32)])


def _state_at(base: State, q6, target, steps: int = 0) -> State:
    """`base` with the arm at q6 (joint 7 at 0), the given target and step counter."""
    q = jnp.asarray(_q7(q6))
    target = jnp.asarray(target, jnp.float32)
    obs = jnp.concatenate([q[:6], target])
    return dataclasses.replace(
        base,
        obs=obs,
        final_obs=obs,
        physics=q,
        info=ReachInfo(target=target, steps=jnp.asarray(steps, jnp.int32)),
    )


def _one_step_target(q6, action: int) -> np.ndarray:
    """A target that `action` from q6 reaches but q6 itself does not.

    It lies 0.75 tolerance beyond the flange's next position, along the direction of motion, so
    the step ends 0.75 tol away and the start is |step length| + 0.75 tol away (> tol as long as
    the step moves the flange by more than 0.25 tol = 5 mm; the caller checks this).
    """
    joint, sign = divmod(action, 2)
    q_next = np.array(q6, np.float64)
    q_next[joint] += OMEGA_RAD * (1.0 - 2.0 * sign)
    p0 = np.asarray(fk(_q7(q6)), np.float64)
    p1 = np.asarray(fk(_q7(q_next)), np.float64)
    direction = (p1 - p0) / np.linalg.norm(p1 - p0)
    return p1 + 0.75 * TOL_M * direction


def _unwrapped(state: State) -> State:
    """A wrapped state with only the env's own metrics, as `AutoReset` passes it to the env."""
    return dataclasses.replace(state, metrics={k: state.metrics[k] for k in ("success", "distance_m")})


def _far_target() -> np.ndarray:
    # The flange at q = 0 (0.088, 0, 0.926) is > 0.3 m from the flange at Q_MID and at the edge
    # poses used below, so no single step gets near it.
    return np.array([0.088, 0.0, 0.926], np.float32)


def _leaves(tree) -> list[np.ndarray]:
    def as_array(x):
        if jnp.issubdtype(x.dtype, jax.dtypes.prng_key):
            return np.asarray(jax.random.key_data(x))
        return np.asarray(x)

    return [as_array(x) for x in jax.tree.leaves(tree)]


def _assert_row_matches(batched, i: int, single) -> None:
    """Row i of a batched pytree equals the per-example pytree `single`."""
    assert jax.tree.structure(batched) == jax.tree.structure(single)
    for rows, x in zip(_leaves(batched), _leaves(single), strict=True):
        y = rows[i]
        assert y.shape == x.shape and y.dtype == x.dtype
        if np.issubdtype(x.dtype, np.floating):
            np.testing.assert_allclose(y, x, rtol=0, atol=1e-6)
        else:
            np.testing.assert_array_equal(y, x)


# ----------------------------------------------------------------------------------------------
# Forward kinematics


# Hand-checked poses. At q = 0 the frames (Craig convention) are, in the base frame:
#   joint 1 axis +z at (0, 0, 0.333);  joint 2 axis +y at (0, 0, 0.333)
#   joint 3 axis +z at (0, 0, 0.649)   (0.333 + d3 = 0.316)
#   joint 4 axis -y at (0.0825, 0, 0.649)
#   joint 5 axis +z at (0, 0, 1.033)   (x back by a4 = -0.0825, up by d5 = 0.384)
#   joint 6 axis -y at (0, 0, 1.033);  joint 7 axis -z at (0.088, 0, 1.033)
#   flange 0.107 along joint 7's axis: (0.088, 0, 1.033 - 0.107) = (0.088, 0, 0.926).
# A rotation by +pi/2 about +y maps (x, z) -> (z, -x) (relative to a point on the axis).
HAND_POSES = [
    pytest.param((0, 0, 0, 0, 0, 0, 0), (0.088, 0.0, 0.926), id="zero"),
    # Joint 1 turns everything by +pi/2 about the base z axis: (x, y) -> (-y, x).
    pytest.param((np.pi / 2, 0, 0, 0, 0, 0, 0), (0.0, 0.088, 0.926), id="q1=pi/2"),
    # Joint 2: +pi/2 about +y through (0, 0, 0.333). Flange relative (0.088, 0, 0.593)
    # -> (0.593, 0, -0.088), so (0.593, 0, 0.245).
    pytest.param((0, np.pi / 2, 0, 0, 0, 0, 0), (0.593, 0.0, 0.245), id="q2=pi/2"),
    # Joint 4: -pi/2 about -y is +pi/2 about +y, through (0.0825, 0, 0.649). Flange relative
    # (0.0055, 0, 0.277) -> (0.277, 0, -0.0055), so (0.3595, 0, 0.6435).
    pytest.param((0, 0, 0, -np.pi / 2, 0, 0, 0), (0.3595, 0.0, 0.6435), id="q4=-pi/2"),
    # Joint 6: +pi/2 about -y is -pi/2 about +y, (x, z) -> (-z, x), through (0, 0, 1.033).
    # Flange relative (0.088, 0, -0.107) -> (0.107, 0, 0.088), so (0.107, 0, 1.121).
    pytest.param((0, 0, 0, 0, 0, np.pi / 2, 0), (0.107, 0.0, 1.121), id="q6=pi/2"),
    # Joint 7's axis passes through the flange, so turning it leaves the position alone.
    pytest.param((0, 0, 0, 0, 0, 0, 1.0), (0.088, 0.0, 0.926), id="q7=1"),
]


@pytest.mark.parametrize("q, expected_m", HAND_POSES)
def test_fk_matches_hand_checked_pose(q, expected_m):
    np.testing.assert_allclose(fk(jnp.asarray(q, jnp.float32)), expected_m, atol=1e-6)


def test_flange_rotation_at_zero_is_flipped_about_x():
    # At q = 0 only the alpha turns act: joints 2-5 give -pi/2 + pi/2 + pi/2 - pi/2 = 0 about x,
    # joints 6 and 7 add pi/2 each, so the flange frame is Rot_x(pi), its z pointing down.
    pose = np.asarray(flange(jnp.zeros(7)))
    np.testing.assert_allclose(pose[:3, :3], np.diag([1.0, -1.0, -1.0]), atol=1e-6)
    np.testing.assert_allclose(pose[3], [0, 0, 0, 1], atol=0)


@pytest.fixture(scope="module")
def mujoco_flange_poses():
    """300 random joint vectors and MuJoCo's flange position (300, 3) and rotation (300, 3, 3)."""
    model = mujoco.MjModel.from_xml_path(str(MJCF_PATH))
    data = mujoco.MjData(model)
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "flange")
    assert model.nq == 7 and site >= 0
    qs = np.random.default_rng(0).uniform(-np.pi, np.pi, size=(300, 7))
    positions, rotations = [], []
    for q in qs:
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        positions.append(data.site_xpos[site].copy())
        rotations.append(data.site_xmat[site].reshape(3, 3).copy())
    return qs, np.stack(positions), np.stack(rotations)


def test_fk_position_matches_mujoco(mujoco_flange_poses):
    qs, positions, _ = mujoco_flange_poses
    np.testing.assert_allclose(fk(jnp.asarray(qs, jnp.float32)), positions, rtol=0, atol=1e-5)


def test_flange_rotation_matches_mujoco(mujoco_flange_poses):
    qs, positions, rotations = mujoco_flange_poses
    poses = np.asarray(flange(jnp.asarray(qs, jnp.float32)))
    np.testing.assert_allclose(poses[:, :3, :3], rotations, rtol=0, atol=1e-5)
    np.testing.assert_allclose(poses[:, :3, 3], positions, rtol=0, atol=1e-5)


# Product of exponentials (Lynch & Park, space frame): T(q) = e^[S1]q1 ... e^[S7]q7 M, with the
# revolute screw axes and home pose M read off the q = 0 frames listed above HAND_POSES.
SCREW_AXES = (  # (unit axis, a point on it), base frame, metres
    ((0, 0, 1), (0, 0, 0.333)),
    ((0, 1, 0), (0, 0, 0.333)),
    ((0, 0, 1), (0, 0, 0.649)),
    ((0, -1, 0), (0.0825, 0, 0.649)),
    ((0, 0, 1), (0, 0, 1.033)),
    ((0, -1, 0), (0, 0, 1.033)),
    ((0, 0, -1), (0.088, 0, 1.033)),
)
HOME = np.array([[1, 0, 0, 0.088], [0, -1, 0, 0], [0, 0, -1, 0.926], [0, 0, 0, 1]], np.float64)


def _rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues: rotation matrix of `angle` rad about the unit `axis`."""
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def _poe_flange(q: np.ndarray) -> np.ndarray:
    pose = np.eye(4)
    for (axis, point), angle in zip(SCREW_AXES, q, strict=True):
        rot = _rotation_about(np.asarray(axis, np.float64), angle)
        screw = np.eye(4)
        # Turning about an axis through `point`: x -> R (x - point) + point.
        screw[:3, :3] = rot
        screw[:3, 3] = (np.eye(3) - rot) @ np.asarray(point, np.float64)
        pose = pose @ screw
    return pose @ HOME


@settings(max_examples=200, derandomize=True, deadline=None)
@given(arrays(np.float64, (7,), elements=st.floats(-np.pi, np.pi)))
def test_flange_pose_matches_product_of_exponentials(q):
    expected = _poe_flange(q)
    pose = np.asarray(flange(jnp.asarray(q, jnp.float32)))
    np.testing.assert_allclose(pose, expected, rtol=0, atol=1e-5)


@pytest.mark.parametrize("lead", [(), (5,), (2, 3)], ids=str)
def test_fk_is_batched_over_leading_axes(lead):
    qs = np.random.default_rng(1).uniform(-np.pi, np.pi, size=lead + (7,)).astype(np.float32)
    positions = forward_kinematics(jnp.asarray(qs))
    poses = flange_transform(jnp.asarray(qs))
    assert positions.shape == lead + (3,)
    assert poses.shape == lead + (4, 4)
    flat_q = qs.reshape(-1, 7)
    per_row = np.stack([np.asarray(flange(q)) for q in flat_q])
    np.testing.assert_allclose(np.asarray(poses).reshape(-1, 4, 4), per_row, rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.asarray(positions).reshape(-1, 3), per_row[:, :3, 3], atol=1e-6)


def test_joint_axes_at_zero_are_the_screw_axes():
    axes, points, position = (np.asarray(x) for x in panda.joint_axes(jnp.zeros(7)))
    np.testing.assert_allclose(position, [0.088, 0.0, 0.926], atol=1e-6)
    for i, (axis, point) in enumerate(SCREW_AXES):
        np.testing.assert_allclose(axes[i], axis, atol=1e-6)
        np.testing.assert_allclose(np.cross(points[i] - np.asarray(point), axes[i]), 0.0, atol=1e-6)  # same line


@settings(max_examples=25, derandomize=True, deadline=None)
@given(arrays(np.float64, (7,), elements=st.floats(-np.pi, np.pi)))
def test_flange_jacobian_matches_central_differences_of_the_product_of_exponentials(q):
    h = 1e-5
    columns = [(_fk64(q + h * np.eye(7)[i]) - _fk64(q - h * np.eye(7)[i])) / (2 * h) for i in range(7)]
    jacobian = np.asarray(panda.flange_jacobian(jnp.asarray(q, jnp.float32)))
    assert jacobian.shape == (3, 7)
    np.testing.assert_allclose(jacobian, np.stack(columns, axis=-1), rtol=0, atol=1e-5)


@settings(max_examples=25, derandomize=True, deadline=None)
@given(arrays(np.float64, (7,), elements=st.floats(-np.pi, np.pi)), st.floats(0.01, 1.0))
def test_flange_after_steps_is_the_flange_of_each_single_joint_step(q, angle):
    moved = np.asarray(panda.flange_after_steps(jnp.asarray(q, jnp.float32), angle))
    assert moved.shape == (7, 2, 3)
    for i in range(7):
        for j, sign in enumerate((1.0, -1.0)):
            np.testing.assert_allclose(moved[i, j], _fk64(q + sign * angle * np.eye(7)[i]), rtol=0, atol=1e-5)


# ----------------------------------------------------------------------------------------------
# Reset and targets


def test_reset_observation_is_joints_1_to_6_then_target():
    state = reset(jax.random.key(0))
    assert state.obs.shape == (9,) and state.obs.dtype == jnp.float32
    np.testing.assert_array_equal(state.obs[:6], state.physics[:6])
    np.testing.assert_array_equal(state.obs[6:], state.info.target)
    assert state.physics.shape == (7,) and float(state.physics[6]) == 0.0
    assert int(state.info.steps) == 0 and float(state.reward) == 0.0
    assert not bool(state.terminated) and not bool(state.truncated)
    np.testing.assert_array_equal(state.final_obs, state.obs)


def test_reset_pose_lies_in_workspace():
    states = batched_reset(jax.random.split(jax.random.key(1), NUM_RESETS))
    assert np.all(np.abs(np.asarray(states.physics[:, :6])) <= LIMIT_RAD + 1e-6)
    np.testing.assert_array_equal(states.physics[:, 6], 0.0)


def test_reset_targets_lie_within_reach_sphere():
    # Joint 2 sits at (0, 0, 0.333) for every q. From there to joint 4's origin is
    # |(0.316, 0.0825)|, from joint 4 to joints 5/6 |(0.0825, 0.384)|, from joint 6 to the flange
    # |(0.088, 0.107)|, each pair perpendicular, so no flange position is farther than their sum.
    reach_m = np.hypot(0.316, 0.0825) + np.hypot(0.0825, 0.384) + np.hypot(0.088, 0.107)
    states = batched_reset(jax.random.split(jax.random.key(2), NUM_RESETS))
    from_shoulder = np.linalg.norm(np.asarray(states.info.target) - [0.0, 0.0, 0.333], axis=-1)
    assert np.all(from_shoulder <= reach_m + 1e-5)
    assert np.ptp(from_shoulder) > 0.1  # the targets spread out rather than sitting at one point


def test_draw_target_is_flange_of_a_workspace_pose_near_q():
    # The spec fixes only: each candidate within +-target_span_deg of q, clipped into the
    # workspace, joint 7 at 0; the target is the flange position of the first candidate at least
    # min_target_distance_m from the flange (of the last one if none is).
    # Near the workspace edge on joints 1, 2 and 6, so that clipping to +-120 deg matters.
    q = jnp.asarray(_q7((2.0, -2.0, 0.5, -1.0, 0.3, 2.09)))
    keys = jax.random.split(jax.random.key(3), 300)
    candidates_and_targets = jax.jit(lambda k, q: (jax.vmap(ENV.target_candidates, in_axes=(0, None))(k, q),
                                                   jax.vmap(ENV._draw_target, in_axes=(0, None))(k, q)))
    q_cands, targets = (np.asarray(x, np.float64) for x in candidates_and_targets(keys, q))
    span_rad = np.deg2rad(ENV.config.target_span_deg)
    assert q_cands.shape == (300, panda.TARGET_CANDIDATES, 7)
    np.testing.assert_array_equal(q_cands[..., 6], 0.0)
    assert np.all(np.abs(q_cands[..., :6]) <= np.float32(LIMIT_RAD))
    assert np.all(np.abs(q_cands[..., :6] - np.asarray(q[:6])) <= span_rad + 1e-6)
    assert np.any(np.abs(q_cands[..., :6]) == np.float32(LIMIT_RAD))  # the clip was exercised
    flange = _poe_flange(np.asarray(q, np.float64))[:3, 3]
    for target, row in zip(targets, q_cands, strict=True):
        xyz = np.stack([_poe_flange(qc)[:3, 3] for qc in row])
        far = np.linalg.norm(xyz - flange, axis=-1) >= ENV.config.min_target_distance_m
        chosen = np.argmax(far) if far.any() else len(row) - 1
        np.testing.assert_allclose(target, xyz[chosen], rtol=0, atol=1e-5)


def test_reset_targets_are_not_within_tolerance_of_the_start():
    states = batched_reset(jax.random.split(jax.random.key(4), NUM_RESETS))
    start = np.asarray(forward_kinematics(states.physics))
    distance = np.linalg.norm(np.asarray(states.info.target) - start, axis=-1)
    assert np.mean(distance < ENV.config.tolerance_m) < 1e-3
    assert np.mean(distance >= ENV.config.min_target_distance_m - 1e-5) > 0.99


@pytest.mark.parametrize("start", ["reset", "reset_from"])
def test_episode_start_draws_target_around_start_pose(monkeypatch, start):
    # reset: around the random start pose; reset_from (inside the workspace): around the kept pose.
    calls = []
    draw = PandaReach._draw_target

    def spy_draw(self, key, q, *flange):
        target = draw(self, key, q, *flange)
        calls.append((np.asarray(q), np.asarray(target)))
        return target

    monkeypatch.setattr(PandaReach, "_draw_target", spy_draw)
    key = jax.random.key(17)
    if start == "reset":
        state = ENV.reset(key)
        expected_q = np.asarray(state.physics)
    else:
        q_edge = _q7((LIMIT_RAD,) + Q_MID[1:])
        state = ENV.reset_from(_state_at(reset(key), q_edge[:6], _far_target()), key)
        expected_q = q_edge
    assert len(calls) == 1
    q_drawn_from, target = calls[0]
    np.testing.assert_allclose(q_drawn_from, expected_q, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(state.physics), q_drawn_from)
    np.testing.assert_array_equal(np.asarray(state.info.target), target)


def test_reset_from_outside_the_workspace_starts_from_a_random_pose():
    # The violating pose is infeasible; clipping it back onto the edge made a trap (docs/envs.md).
    q_outside = _q7((LIMIT_RAD + OMEGA_RAD,) + Q_MID[1:])
    keys = jax.random.split(jax.random.key(18), 64)
    base = _state_at(reset(jax.random.key(17)), q_outside[:6], _far_target())
    states = batched_reset_from(base, keys)
    q = np.asarray(states.physics)
    assert np.all(np.abs(q[:, :6]) <= LIMIT_RAD + 1e-6)
    np.testing.assert_array_equal(q[:, 6], 0.0)
    assert np.min(np.linalg.norm(q[:, :6] - np.clip(q_outside[:6], -LIMIT_RAD, LIMIT_RAD), axis=-1)) > 1e-3
    assert np.ptp(q[:, 0]) > 1.0  # spread over the workspace, not pinned to the edge


# ----------------------------------------------------------------------------------------------
# Step


@pytest.mark.parametrize("action", range(12))
def test_action_moves_exactly_one_joint_by_omega(action):
    state = _state_at(reset(jax.random.key(4)), Q_MID, _far_target())
    after = step(state, jnp.asarray(action, jnp.int32))
    joint, sign = divmod(action, 2)
    expected = np.zeros(7)
    expected[joint] = OMEGA_RAD if sign == 0 else -OMEGA_RAD
    np.testing.assert_allclose(after.physics - state.physics, expected, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(after.obs[:6], after.physics[:6])


def test_joint_7_stays_zero_under_random_actions():
    actions = jax.random.randint(jax.random.key(5), (50,), 0, 12)
    state = _state_at(reset(jax.random.key(6)), Q_MID, _far_target())
    for action in actions:
        state = step(state, action)
        assert float(state.physics[6]) == 0.0


def test_reaching_target_gives_plus_one_and_terminates():
    target = _one_step_target(Q_MID, action=2)
    state = _state_at(reset(jax.random.key(7)), Q_MID, target)
    assert np.linalg.norm(np.asarray(fk(state.physics)) - target) > TOL_M  # not reached yet
    after = step(state, jnp.asarray(2, jnp.int32))
    assert float(after.reward) == 1.0
    assert bool(after.terminated) and not bool(after.truncated)
    assert float(after.metrics["success"]) == 1.0


def test_reaching_target_on_last_step_is_success_not_timeout():
    target = _one_step_target(Q_MID, action=2)
    state = _state_at(reset(jax.random.key(8)), Q_MID, target, steps=TIMEOUT - 1)
    after = step(state, jnp.asarray(2, jnp.int32))
    assert float(after.reward) == 1.0
    assert bool(after.terminated) and not bool(after.truncated)


@pytest.mark.parametrize("joint, sign", [(0, 0), (3, 1), (5, 0)])
def test_leaving_workspace_gives_minus_one_and_terminates(joint, sign):
    q6 = np.array(Q_MID)
    q6[joint] = LIMIT_RAD if sign == 0 else -LIMIT_RAD  # on the edge, stepping outward
    state = _state_at(reset(jax.random.key(9)), q6, _far_target())
    after = step(state, jnp.asarray(2 * joint + sign, jnp.int32))
    assert float(after.reward) == -1.0
    assert bool(after.terminated) and not bool(after.truncated)
    assert float(after.metrics["success"]) == 0.0


def test_timeout_gives_minus_one_and_terminates_as_in_the_paper():
    state = _state_at(reset(jax.random.key(10)), Q_MID, _far_target(), steps=TIMEOUT - 1)
    after = step(state, jnp.asarray(0, jnp.int32))
    assert int(after.info.steps) == TIMEOUT
    assert float(after.reward) == -1.0
    assert bool(after.terminated) and not bool(after.truncated)


def test_timeout_truncates_when_configured():
    env = PandaReach(dataclasses.replace(ENV.config, timeout_terminates=False))
    state = _state_at(env.reset(jax.random.key(10)), Q_MID, _far_target(), steps=TIMEOUT - 1)
    after = env.step(state, jnp.asarray(0, jnp.int32))
    assert float(after.reward) == -1.0
    assert bool(after.truncated) and not bool(after.terminated)


_EDGE = (LIMIT_RAD,) + Q_MID[1:]
INTERMEDIATE = [
    pytest.param(Q_MID, 0, 0, id="mid-workspace"),
    pytest.param(_EDGE, 1, 0, id="edge-stepping-inward"),  # q1 = +120 deg, action 1 = q1 minus
    pytest.param(Q_MID, 0, TIMEOUT - 2, id="one-step-before-timeout"),
]


@pytest.mark.parametrize("q6, action, steps", INTERMEDIATE)
def test_intermediate_step_gives_zero_and_no_flags(q6, action, steps):
    state = _state_at(reset(jax.random.key(11)), q6, _far_target(), steps=steps)
    after = step(state, jnp.asarray(action, jnp.int32))
    assert float(after.reward) == 0.0
    assert not bool(after.terminated) and not bool(after.truncated)
    assert int(after.info.steps) == steps + 1
    np.testing.assert_array_equal(after.info.target, state.info.target)


def test_step_away_from_one_step_target_is_not_a_success():
    target = _one_step_target(Q_MID, action=2)  # joint 2 plus would reach it; minus moves away
    state = _state_at(reset(jax.random.key(12)), Q_MID, target)
    after = step(state, jnp.asarray(3, jnp.int32))
    assert float(after.reward) == 0.0 and not bool(after.terminated)


# ----------------------------------------------------------------------------------------------
# AutoReset


def _ending(kind: str) -> tuple[State, int]:
    """A wrapped state one action away from ending the episode in `kind`, and that action."""
    base = wrapped_reset(jax.random.key(13))
    if kind == "reached":
        return _state_at(base, Q_MID, _one_step_target(Q_MID, action=2)), 2
    if kind == "left":
        return _state_at(base, _EDGE, _far_target()), 0  # q1 = +120 deg, q1 plus
    return _state_at(base, Q_MID, _far_target(), steps=TIMEOUT - 1), 0  # timeout


@pytest.mark.parametrize("kind", ["reached", "timeout"])
def test_autoreset_next_episode_starts_from_last_pose(kind):
    state, action = _ending(kind)
    last = step(_unwrapped(state), jnp.asarray(action, jnp.int32))
    out = wrapped_step(state, jnp.asarray(action, jnp.int32))
    expected_q = np.asarray(last.physics)
    np.testing.assert_allclose(out.physics, expected_q, rtol=0, atol=1e-6)
    np.testing.assert_allclose(out.obs[:6], expected_q[:6], rtol=0, atol=1e-6)
    assert int(out.info.steps) == 0
    assert np.linalg.norm(np.asarray(out.info.target) - np.asarray(state.info.target)) > 1e-3
    np.testing.assert_array_equal(out.obs[6:], out.info.target)


def test_autoreset_after_leaving_starts_inside_the_workspace_elsewhere():
    state, action = _ending("left")
    last = step(_unwrapped(state), jnp.asarray(action, jnp.int32))
    assert abs(float(last.physics[0])) > LIMIT_RAD
    out = wrapped_step(state, jnp.asarray(action, jnp.int32))
    q = np.asarray(out.physics)
    assert np.all(np.abs(q[:6]) <= LIMIT_RAD + 1e-6)
    assert np.linalg.norm(q[:6] - np.clip(np.asarray(last.physics[:6]), -LIMIT_RAD, LIMIT_RAD)) > 1e-3
    assert int(out.info.steps) == 0
    np.testing.assert_allclose(out.obs[:6], q[:6], rtol=0, atol=1e-6)


@pytest.mark.parametrize("kind", ["reached", "left", "timeout"])
def test_autoreset_final_obs_is_last_obs_of_ended_episode(kind):
    state, action = _ending(kind)
    last = step(_unwrapped(state), jnp.asarray(action, jnp.int32))
    out = wrapped_step(state, jnp.asarray(action, jnp.int32))
    np.testing.assert_array_equal(out.final_obs, last.obs)
    np.testing.assert_array_equal(out.final_obs[6:], state.info.target)
    assert float(out.reward) == float(last.reward)
    assert bool(out.terminated) == bool(last.terminated)
    assert bool(out.truncated) == bool(last.truncated)


def test_autoreset_reports_ended_episode_statistics():
    state, action = _ending("reached")
    out = wrapped_step(state, jnp.asarray(action, jnp.int32))
    assert float(out.metrics["done"]) == 1.0
    assert float(out.metrics["done_return"]) == 1.0
    assert float(out.metrics["done_length"]) == 1.0
    assert float(out.metrics["done_success"]) == 1.0
    assert float(out.metrics["episode_return"]) == 0.0
    assert float(out.metrics["episode_length"]) == 0.0


def test_autoreset_mid_episode_step_keeps_episode():
    base = wrapped_reset(jax.random.key(14))
    state = _state_at(base, Q_MID, _far_target(), steps=3)
    out = wrapped_step(state, jnp.asarray(0, jnp.int32))
    assert int(out.info.steps) == 4
    np.testing.assert_array_equal(out.info.target, state.info.target)
    np.testing.assert_array_equal(out.final_obs, out.obs)
    assert float(out.metrics["done"]) == 0.0
    assert float(out.metrics["episode_length"]) == 1.0


# ----------------------------------------------------------------------------------------------
# vmap


NUM_ENVS = 16


def test_vmap_reset_and_step_match_per_example_calls():
    keys = jax.random.split(jax.random.key(15), NUM_ENVS)
    actions = jnp.arange(NUM_ENVS, dtype=jnp.int32) % 12
    states = batched_reset(keys)
    stepped = batched_step(states, actions)
    for i, key in enumerate(keys):
        single = reset(key)
        _assert_row_matches(states, i, single)
        _assert_row_matches(stepped, i, step(single, actions[i]))


def test_vmap_autoreset_step_matches_per_example_calls():
    # Half the envs sit on the workspace edge and step outward, so both branches of the
    # auto-reset select are taken within one batch.
    keys = jax.random.split(jax.random.key(16), NUM_ENVS)
    singles = []
    for i, key in enumerate(keys):
        state = wrapped_reset(key)
        if i % 2 == 0:
            state = _state_at(state, _EDGE, _far_target())
        singles.append(state)
    actions = jnp.asarray([0 if i % 2 == 0 else i % 12 for i in range(NUM_ENVS)], jnp.int32)
    batch = jax.tree.map(lambda *xs: jnp.stack(xs), *singles)
    stepped = batched_wrapped_step(batch, actions)
    assert np.asarray(stepped.metrics["done"])[::2].tolist() == [1.0] * (NUM_ENVS // 2)
    for i, single in enumerate(singles):
        _assert_row_matches(stepped, i, wrapped_step(single, actions[i]))


# ---- the kinematic teacher (imitation pre-training) -----------------------------------------------


def test_teacher_takes_the_step_that_brings_the_flange_closest():
    env = ENV
    states = batched_reset(jax.random.split(jax.random.key(3), NUM_ENVS))
    chosen = np.asarray(teacher(states.obs))
    for i, action in enumerate(chosen):
        q0 = np.asarray(states.physics[i])
        target = np.asarray(states.info.target[i])
        moves = [q0 + np.deg2rad(env.config.omega_deg) * (1 - 2 * (a % 2)) * np.eye(7)[a // 2] for a in range(12)]
        distances = [np.linalg.norm(np.asarray(fk(jnp.asarray(q, jnp.float32))) - target) for q in moves]
        assert distances[action] <= min(distances) + 1e-5  # float32 FK


def test_teacher_reaches_nearly_every_target():
    """The one-step greedy controller succeeds in about 99 % of episodes (docs/envs.md)."""
    env = AutoReset(PandaReach())
    teacher = env.env.demonstration_policy()
    n = 200

    @jax.jit
    def first_episodes(key):
        state = jax.vmap(env.reset)(jax.random.split(key, n))

        def body(carry, _):
            state, done, success = carry
            state = jax.vmap(env.step)(state, teacher(state.obs))
            ended = (state.metrics["done"] > 0) & ~done
            return (state, done | ended, success + jnp.where(ended, state.metrics["done_success"], 0.0)), None

        (_, done, success), _ = jax.lax.scan(body, (state, jnp.zeros(n, bool), jnp.zeros(n)), None,
                                             length=env.spec.max_steps)
        return done, success

    done, success = first_episodes(jax.random.key(0))
    assert bool(jnp.all(done))
    assert float(success.mean()) >= 0.97


def test_direction_observation_is_sin_cos_and_target_then_the_unit_offset_and_its_length_in_tolerances():
    plain, direction = PandaReach(), PandaReach(panda.PandaReachConfig(observation="direction"))
    assert direction.spec.obs_shape == (19,)

    @jax.jit
    def frames(keys, actions):
        """Both envs' observations and what is read off them at the reset, then after a step."""
        a, b = jax.vmap(plain.reset)(keys), jax.vmap(direction.reset)(keys)
        out = []
        for _ in range(2):  # the reset's observation, then a step's
            q, target = direction.decode(b.obs)
            frame = dict(a_obs=a.obs, b_obs=b.obs, q=q, target=target, b_target=b.info.target,
                         b_flange=forward_kinematics(b.physics), b_teacher=direction.demonstration_policy()(b.obs),
                         a_teacher=plain.demonstration_policy()(a.obs))
            a, b = jax.vmap(plain.step)(a, actions), jax.vmap(direction.step)(b, actions)
            out.append(dict(frame, a_reward=a.reward, b_reward=b.reward))
        return out

    for f in jax.device_get(frames(jax.random.split(jax.random.key(6), 8), jnp.arange(8) % 12)):
        joints = np.asarray(f["a_obs"][:, :6])
        np.testing.assert_allclose(np.asarray(f["b_obs"][:, :6]), np.sin(joints), atol=1e-6)
        np.testing.assert_allclose(np.asarray(f["b_obs"][:, 6:12]), np.cos(joints), atol=1e-6)
        np.testing.assert_array_equal(np.asarray(f["b_obs"][:, 12:15]), np.asarray(f["a_obs"][:, 6:]))
        np.testing.assert_allclose(np.asarray(f["q"]), joints, atol=1e-6)
        np.testing.assert_array_equal(np.asarray(f["target"]), np.asarray(f["a_obs"][:, 6:]))
        np.testing.assert_array_equal(np.asarray(f["b_teacher"]), np.asarray(f["a_teacher"]))
        offset = np.asarray(f["b_target"]) - np.asarray(f["b_flange"])
        length = np.linalg.norm(offset, axis=-1, keepdims=True)
        np.testing.assert_allclose(np.asarray(f["b_obs"][:, 15:18]), offset / length, atol=1e-5)
        np.testing.assert_allclose(np.asarray(f["b_obs"][:, 18:]), length / 0.02, rtol=1e-5)
        np.testing.assert_array_equal(np.asarray(f["a_reward"]), np.asarray(f["b_reward"]))


def test_jacobian_observation_adds_each_joints_distance_change_per_step_in_tolerances():
    """The 6 features after the "direction" 19 against central differences of the flange's
    distance to the target (the float64 product-of-exponentials model, steps of 1e-4 rad),
    scaled to one omega step and tolerances; and a real omega step moves the distance by about that."""
    direction, jacobian = (PandaReach(panda.PandaReachConfig(observation=o)) for o in ("direction", "jacobian"))
    assert jacobian.spec.obs_shape == (25,)

    @jax.jit
    def resets_and_step(keys, actions):
        """Both envs' resets, then the jacobian env's step and its observation computed afresh."""
        a, b = jax.vmap(direction.reset)(keys), jax.vmap(jacobian.reset)(keys)
        stepped = jax.vmap(jacobian.step)(b, actions)
        fresh = jax.vmap(jacobian._observe)(stepped.physics, stepped.info.target, forward_kinematics(stepped.physics))
        return a, b, stepped, fresh

    a, b, stepped, fresh = resets_and_step(jax.random.split(jax.random.key(7), 8), jnp.arange(8) % 12)
    np.testing.assert_array_equal(np.asarray(b.obs[:, :19]), np.asarray(a.obs))
    q, target = np.asarray(b.physics, np.float64), np.asarray(b.info.target, np.float64)
    h, per_step = 1e-4, OMEGA_RAD / TOL_M
    for i in range(6):
        dq = np.zeros(7)
        dq[i] = h
        distance = lambda p: np.linalg.norm(_fk64(p) - target, axis=-1)  # noqa: E731
        rate = (distance(q + dq) - distance(q - dq)) / (2 * h)
        np.testing.assert_allclose(np.asarray(b.obs[:, 19 + i]), rate * per_step, atol=2e-4)
        dq[i] = OMEGA_RAD  # the first-order change is within a few percent of a tolerance of the real one
        moved = (distance(q + dq) - distance(q)) / TOL_M
        np.testing.assert_allclose(np.asarray(b.obs[:, 19 + i]), moved, atol=0.05)
    # A step's observation is the reset's layout.
    np.testing.assert_allclose(np.asarray(stepped.obs), np.asarray(fresh), atol=1e-6)


def _fk64(q: np.ndarray) -> np.ndarray:
    """Flange positions (..., 3) of poses q (..., 7) in float64, by the product of exponentials above."""
    flanges = [_poe_flange(pose)[:3, 3] for pose in np.reshape(q, (-1, 7))]
    return np.reshape(flanges, np.shape(q)[:-1] + (3,))


def test_action_mask_allows_exactly_the_steps_that_stay_in_the_workspace():
    """At a pose with joint 1 on +120 deg and joint 4 on -120 deg, the mask forbids joint 1's plus
    and joint 4's minus step (actions 0 and 7) and allows the other 10; it is the same for every
    observation layout, agrees with `step`'s violation on random poses near the limits, and always
    leaves one of each joint's two steps."""
    q = jnp.asarray([LIMIT_RAD, 0.3, -0.2, -LIMIT_RAD, 0.5, 1.0, 0.0])
    target = jnp.asarray([0.4, 0.1, 0.5])
    layouts = [PandaReach(panda.PandaReachConfig(observation=observation)) for observation in panda.OBSERVATIONS]
    masks = jax.jit(lambda q, target: [env.action_mask(env._observe(q, target, forward_kinematics(q)))
                                       for env in layouts])(q, target)
    for observation, mask in zip(panda.OBSERVATIONS, masks, strict=True):
        mask = np.asarray(mask)
        assert mask.shape == (12,) and sorted(np.flatnonzero(~mask)) == [0, 7], observation
    env = PandaReach(panda.PandaReachConfig(observation="direction"))
    poses = jax.random.uniform(jax.random.key(8), (64, 7), minval=LIMIT_RAD - 1.5 * OMEGA_RAD, maxval=LIMIT_RAD)
    poses = (poses * jnp.sign(jax.random.normal(jax.random.key(9), (64, 7)))).at[:, 6].set(0.0)

    @jax.jit
    def mask_rewards_outside(poses):
        """The mask at the poses, and per action (12, 64) the step's reward and whether the pose leaves."""
        starts = jax.vmap(lambda p: env._start(jax.random.key(0), p))(poses)
        actions = jnp.arange(12, dtype=jnp.int32)
        rewards = jax.vmap(lambda a: jax.vmap(env.step, in_axes=(0, None))(starts, a).reward)(actions)
        outside = jax.vmap(lambda a: jax.vmap(env._outside)(poses + env._increments()[a]))(actions)
        return env.action_mask(starts.obs), rewards, outside

    mask, rewards, outside = (np.asarray(x) for x in mask_rewards_outside(poses))
    assert 0 < (~mask).sum() < mask.size and np.all(mask.reshape(64, 6, 2).any(axis=-1))
    for action in range(12):
        left = rewards[action] == -1.0
        stays = ~outside[action]
        np.testing.assert_array_equal(mask[:, action], stays)
        assert not np.any(left & mask[:, action])


def test_unknown_observation_is_refused():
    with pytest.raises(ValueError, match="observation"):
        panda.PandaReachConfig(observation="pixels")
