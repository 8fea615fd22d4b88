"""ExplorerBot: ToF ray casting against an independent numpy ray-segment model, the kinematics against
closed forms, collisions, the action tables, the paper's two rewards against numpy, history
stacking, batched auto-reset roll-outs that keep the robot out of every obstacle, and the two
baseline policies (the hand-coded one must collide far less than the random one), the pocket rooms
(alcove geometry by hand, the default draws unchanged) and the wedge diagnosis on a synthetic case.

Few compiled shapes: everything jitted is built once at module level (compiled on first use) or in a
module-scoped fixture, and the kinematic roll-outs share one length.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import envs_mjx
from envs_mjx import explorer_policies as policies
from envs_mjx.core import AutoReset, Box, Discrete
from envs_mjx.explorer import (
    PRESETS,
    Explorer,
    ExplorerConfig,
    bay_boxes,
    cast_rays,
    clearance,
    motor_command,
    pocket_box,
    reward_product,
    reward_sum,
)

# The module's persistent compilation cache: a program equal to one compiled before (the default
# reset of a config whose pocket settings are off, a reset_at of a config differing only in them)
# is loaded, not compiled again.
pytestmark = pytest.mark.usefixtures("jax_cache_dir")

BASE = Explorer(ExplorerConfig())  # the experiment: 10 Hz, action space 3, h = 4, sum reward
DRIVE = Explorer(ExplorerConfig(action_space=0, control_hz=50.0, history=1))  # motor speeds set directly
C = BASE.config
H = C.half_size_m
R = C.robot_radius_m
RANGE = C.sensor_range_m
KINEMATIC_STEPS = 50  # every DRIVE roll-out below is this long (1 s at 50 Hz): one compiled shape
# K boxes that are not there: points at the room corner, which the disc can never reach.
NO_BOXES = np.full((C.num_obstacles, 4), -H, np.float32)

reset_at = jax.jit(BASE.reset_at)
drive_reset_at = jax.jit(DRIVE.reset_at)
step = jax.jit(BASE.step)
drive_step = jax.jit(DRIVE.step)
batched_reset = jax.jit(jax.vmap(BASE.reset))  # every batched reset below is of 256 keys: one compiled shape
# reset_at drawing the room from the key (no boxes given).
drawn_reset_at = jax.jit(lambda key, pose: BASE.reset_at(key, pose))
POCKETS = Explorer(dataclasses.replace(C, pocket_prob=1.0))  # every reset starts in an alcove
pocket_batched_reset = jax.jit(jax.vmap(POCKETS.reset))
pocket_drawn_reset_at = jax.jit(lambda key, pose: POCKETS.reset_at(key, pose))
# The disc's clearance at (N, 2) positions in (N, K, 4) rooms.
batched_clearance = jax.jit(jax.vmap(lambda position, boxes: clearance(position, boxes, H, R)))
true_readings = jax.jit(jax.vmap(BASE.true_readings))
# Rays against the whole room: range 3 m exceeds the room's diagonal, so every distance is exact.
long_rays = jax.jit(jax.vmap(lambda o, d, b: cast_rays(o, d, b, H, 3.0)))


def _roll(env: Explorer):
    def roll(state, actions):
        def body(s, a):
            s = env.step(s, a)
            return s, (s.info.pose, s.info.collisions, s.info.in_contact, s.obs, s.reward)

        return jax.lax.scan(body, state, actions)

    return jax.jit(roll)


drive_roll = _roll(DRIVE)
base_roll = _roll(BASE)


def drive(pose, speeds, boxes=NO_BOXES):
    """DRIVE from `pose` with (T, 2) or (2,) motor speeds; returns the per-step outputs as numpy."""
    speeds = np.broadcast_to(np.asarray(speeds, np.float32), (KINEMATIC_STEPS, 2))
    state = drive_reset_at(jax.random.key(0), jnp.asarray(pose, jnp.float32), jnp.asarray(boxes))
    _, out = drive_roll(state, jnp.asarray(speeds))
    return tuple(np.asarray(x) for x in out)


# ---- an independent numpy model of the sensors: rays against line segments, float64 -----------


def segments(boxes: np.ndarray, half: float) -> np.ndarray:
    """The four walls and every box's four edges as (S, 2, 2) endpoints."""
    corners = lambda x0, y0, x1, y1: [((x0, y0), (x1, y0)), ((x1, y0), (x1, y1)), ((x1, y1), (x0, y1)),
                                      ((x0, y1), (x0, y0))]
    out = corners(-half, -half, half, half)
    for b in boxes:
        out += corners(*b)
    return np.asarray(out, np.float64)


def numpy_ray_distance(origin, direction, segs: np.ndarray, range_m: float) -> float:
    """Smallest t >= 0 with origin + t direction on a segment (parallel ones skipped), capped at range_m."""
    a, e = segs[:, 0], segs[:, 1] - segs[:, 0]
    cross = lambda u, v: u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]
    denom = cross(np.broadcast_to(direction, e.shape), e)
    ok = np.abs(denom) > 1e-12
    safe = np.where(ok, denom, 1.0)
    t = cross(a - origin, e) / safe
    s = cross(a - origin, np.broadcast_to(direction, e.shape)) / safe
    hit = ok & (t >= 0) & (s >= -1e-12) & (s <= 1 + 1e-12)
    return float(min(np.min(np.where(hit, t, np.inf)), range_m))


def random_room(rng: np.random.Generator, num_boxes: int, max_side: float) -> np.ndarray:
    size = rng.uniform(0.05, max_side, (num_boxes, 2))
    centre = rng.uniform(-1, 1, (num_boxes, 2)) * (H - size / 2)
    return np.concatenate([centre - size / 2, centre + size / 2], -1).astype(np.float32)


def disc_is_free(position, boxes, radius) -> bool:
    if np.any(np.abs(position) > H - radius):
        return False
    nearest = np.clip(position, boxes[:, 0:2], boxes[:, 2:4])
    return bool(np.all(np.linalg.norm(position - nearest, axis=-1) >= radius))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_ray_casting_matches_numpy_segments(seed):
    """Each ray's distance to the first wall or box edge, whole-room range, 16 rooms x 4 rays per example."""
    rng = np.random.default_rng(seed)
    rooms, origins, directions = [], [], []
    while len(rooms) < 16:
        boxes = random_room(rng, C.num_obstacles, 0.8)
        origin = rng.uniform(-H, H, (4, 2)).astype(np.float32)
        if not all(disc_is_free(o, boxes, 1e-3) for o in origin):
            continue
        angle = rng.uniform(-np.pi, np.pi, 4)
        angle[0] = rng.choice([0.0, np.pi / 2, np.pi, -np.pi / 2])  # axis-aligned rays: the slab's edge case
        rooms.append(boxes)
        origins.append(origin)
        directions.append(np.stack([np.cos(angle), np.sin(angle)], -1).astype(np.float32))
    got = np.asarray(long_rays(jnp.asarray(np.stack(origins)), jnp.asarray(np.stack(directions)),
                               jnp.asarray(np.stack(rooms))))
    for i in range(16):
        segs = segments(rooms[i].astype(np.float64), H)
        want = [numpy_ray_distance(origins[i][j].astype(np.float64), directions[i][j].astype(np.float64), segs, 3.0)
                for j in range(4)]
        np.testing.assert_allclose(got[i], want, atol=2e-6)


def test_sensor_readings_match_numpy_at_robot_poses():
    """ToF readings at valid poses in cluttered rooms: rim origins at the sensor bearings, range 20 cm."""
    rng = np.random.default_rng(4)
    poses, rooms = [], []
    while len(poses) < 256:
        boxes = random_room(rng, C.num_obstacles, 0.6)
        position = rng.uniform(-H, H, 2)
        if disc_is_free(position, boxes, R):
            poses.append([*position, rng.uniform(-np.pi, np.pi)])
            rooms.append(boxes)
    poses, rooms = np.asarray(poses, np.float32), np.stack(rooms)
    got = np.asarray(true_readings(jnp.asarray(poses), jnp.asarray(rooms)))
    bearings = np.deg2rad(np.asarray(C.sensor_angles_deg))
    want = np.empty_like(got)
    for i, (x, y, theta) in enumerate(poses.astype(np.float64)):
        segs = segments(rooms[i].astype(np.float64), H)
        for j, b in enumerate(bearings):
            u = np.array([np.cos(theta + b), np.sin(theta + b)])
            want[i, j] = numpy_ray_distance(np.array([x, y]) + R * u, u, segs, RANGE) / RANGE
    assert 0.15 < np.mean(want < 1) < 0.9  # the rooms are cluttered enough to test distances, not only 1s
    np.testing.assert_allclose(got, want, atol=2e-5)


def test_readings_are_one_with_nothing_in_range():
    state = reset_at(jax.random.key(1), jnp.array([0.0, 0.0, 0.7]), jnp.asarray(NO_BOXES))
    np.testing.assert_array_equal(np.asarray(state.obs[2:6]), np.ones(4, np.float32))


@pytest.mark.parametrize("obstacle", ["wall", "box"])
def test_reading_is_the_normalised_distance_to_a_flat_face(obstacle):
    """Facing a flat face 10 cm ahead of the rim: sensor at bearing b on the rim sees (0.1 + r (1 - cos b)) / cos b."""
    gap = 0.1
    if obstacle == "wall":
        x, boxes = H - R - gap, NO_BOXES
    else:
        x = 0.0
        boxes = NO_BOXES.copy()
        boxes[0] = (R + gap, -0.5, R + gap + 0.2, 0.5)
    state = reset_at(jax.random.key(2), jnp.array([x, 0.0, 0.0]), jnp.asarray(boxes))
    bearings = np.deg2rad(np.asarray(C.sensor_angles_deg))
    want = np.minimum((gap + R * (1 - np.cos(bearings))) / np.cos(bearings), RANGE) / RANGE
    np.testing.assert_allclose(np.asarray(state.obs[2:6]), want, atol=1e-6)
    assert want[1] < 1 and want[0] < 1  # both the inner and the outer pair see it


def test_sensors_are_ordered_left_to_right():
    """A box on the robot's left front is seen by tof^(1) (bearing +45 deg) and not by tof^(4)."""
    boxes = NO_BOXES.copy()
    boxes[0] = (0.05, 0.1, 0.25, 0.3)  # ahead-left of a robot at the origin facing +x
    readings = np.asarray(reset_at(jax.random.key(3), jnp.zeros(3), jnp.asarray(boxes)).obs[2:6])
    assert readings[0] < 1 and readings[3] == 1


# ---- kinematics ------------------------------------------------------------------------------


def test_equal_speeds_drive_a_straight_line():
    poses = drive([-0.5, 0.2, 0.3], [0.5, 0.5])[0]
    t = np.arange(1, KINEMATIC_STEPS + 1) * DRIVE.config.physics_dt_s
    want = np.stack([-0.5 + 0.5 * t * np.cos(0.3), 0.2 + 0.5 * t * np.sin(0.3), np.full_like(t, 0.3)], -1)
    np.testing.assert_allclose(poses, want, atol=1e-5)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_opposite_speeds_turn_on_the_spot(sign):
    """Right wheel forward, left back turns left (counter-clockwise): rate 2 m v_max / wheel base."""
    poses = drive([0.1, -0.2, 0.0], [-0.25 * sign, 0.25 * sign])[0]
    t = np.arange(1, KINEMATIC_STEPS + 1) * DRIVE.config.physics_dt_s
    rate = 2 * 0.25 * C.max_wheel_speed_m_s / C.wheel_base_m
    turned = (sign * rate * t + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(poses[:, 0:2], np.broadcast_to([0.1, -0.2], (KINEMATIC_STEPS, 2)), atol=1e-6)
    np.testing.assert_allclose(np.angle(np.exp(1j * (poses[:, 2] - turned))), 0.0, atol=1e-4)
    assert sign * poses[0, 2] > 0


def test_unequal_speeds_drive_an_arc_of_the_right_radius():
    """Radius (b / 2) (m_r + m_l) / (m_r - m_l) about the centre on the inner side."""
    m_left, m_right = 0.2, 0.6
    radius = C.wheel_base_m / 2 * (m_right + m_left) / (m_right - m_left)
    start = np.array([0.1, -0.3, 0.4])
    centre = start[0:2] + radius * np.array([-np.sin(start[2]), np.cos(start[2])])
    poses = drive(start, [m_left, m_right])[0]
    np.testing.assert_allclose(np.linalg.norm(poses[:, 0:2] - centre, axis=-1), radius, atol=1e-5)
    t = np.arange(1, KINEMATIC_STEPS + 1) * DRIVE.config.physics_dt_s
    rate = (m_right - m_left) * C.max_wheel_speed_m_s / C.wheel_base_m
    np.testing.assert_allclose(np.angle(np.exp(1j * (poses[:, 2] - start[2] - rate * t))), 0.0, atol=1e-4)


def test_control_rate_leaves_the_physics_unchanged():
    """Action space 3's "turn left" (-1, 0) at 10 Hz (5 sub-steps a step) passes the poses of 50 Hz every 5th step."""
    fast = drive([0.0, 0.0, 1.0], [-1.0, 0.0])[0]
    state = reset_at(jax.random.key(0), jnp.array([0.0, 0.0, 1.0]), jnp.asarray(NO_BOXES))
    slow = np.asarray(base_roll(state, jnp.full((KINEMATIC_STEPS,), 2, jnp.int32))[1][0])
    np.testing.assert_allclose(slow[:10], fast[4::5], atol=1e-5)


# ---- collisions ------------------------------------------------------------------------------


def test_driving_into_a_wall_stops_the_robot_and_counts_one_collision():
    start = [H - R - 0.05, 0.0, 0.0]
    poses, collisions, in_contact, obs, _ = drive(start, [1.0, 1.0])
    assert np.all(poses[:, 0] <= H - R)
    assert poses[-1, 0] > H - R - C.max_wheel_speed_m_s * DRIVE.config.physics_dt_s  # stopped within a sub-step
    np.testing.assert_array_equal(poses[3:, 0], poses[3, 0])  # and stays there
    assert collisions[-1] == 1 and in_contact[-1]  # pressing on counts once
    np.testing.assert_array_equal(obs[-1, 0:2], [1.0, 1.0])  # the motors keep turning


def test_a_blocked_robot_that_starts_touching_stays_put_but_can_turn():
    start = np.array([0.0, 0.0, 0.0], np.float32)
    boxes = NO_BOXES.copy()
    boxes[0] = (R + 1e-4, -0.3, R + 0.3, 0.3)
    speeds = np.zeros((KINEMATIC_STEPS, 2), np.float32)
    speeds[:25] = (1.0, 1.0)  # into the box: every sub-step is undone
    speeds[25:] = (0.0, 1.0)  # pivot on the left wheel: the move is undone, the turn kept
    poses, collisions, *_ = drive(start, speeds, boxes)
    np.testing.assert_array_equal(poses[:25], np.broadcast_to(start, (25, 3)))
    np.testing.assert_array_equal(poses[25:30, 0:2], np.zeros((5, 2)))
    assert poses[29, 2] > 0.5 and collisions[-1] == 1


def test_backing_off_and_hitting_again_counts_two_collisions():
    speeds = np.zeros((KINEMATIC_STEPS, 2), np.float32)
    speeds[:10] = (1.0, 1.0)  # 0.2 m: reaches the wall 5 cm ahead
    speeds[10:20] = (-0.5, -0.5)  # 0.1 m back: beyond contact_release_m
    speeds[20:] = (1.0, 1.0)
    poses, collisions, in_contact, *_ = drive([H - R - 0.05, 0.0, 0.0], speeds)
    assert collisions[9] == 1 and not in_contact[19] and collisions[19] == 1
    assert collisions[-1] == 2 and in_contact[-1]


def test_collisions_are_counted_in_metrics_and_do_not_end_the_episode():
    state = drive_reset_at(jax.random.key(0), jnp.array([H - R - 0.01, 0.0, 0.0]), jnp.asarray(NO_BOXES))
    state = drive_step(state, jnp.ones(2))
    assert float(state.metrics["collisions"]) == 1.0 and int(state.info.collisions) == 1
    assert not bool(state.terminated) and not bool(state.truncated)


def test_collision_penalty_is_taken_once_per_collision_started():
    """With collision_penalty p, the step that starts a collision pays p less than the paper's reward;
    pressing on (the same collision) pays nothing extra."""
    penalised = Explorer(dataclasses.replace(DRIVE.config, collision_penalty=5.0))
    start = jnp.array([H - R - 0.01, 0.0, 0.0])

    @jax.jit
    def three_steps(start):
        """Both envs from `start` into the wall: per step the plain reward, the penalised one and its collisions."""
        plain_state = DRIVE.reset_at(jax.random.key(0), start, jnp.asarray(NO_BOXES))
        penal_state = penalised.reset_at(jax.random.key(0), start, jnp.asarray(NO_BOXES))
        out = []
        for _ in range(3):
            plain_state, penal_state = DRIVE.step(plain_state, jnp.ones(2)), penalised.step(penal_state, jnp.ones(2))
            out.append((plain_state.reward, penal_state.reward, penal_state.info.collisions))
        return out

    for k, (plain_reward, penal_reward, collisions) in enumerate(three_steps(start)):
        assert int(collisions) == 1
        want = float(plain_reward) - (5.0 if k == 0 else 0.0)
        assert float(penal_reward) == pytest.approx(want, abs=1e-6)


def test_collision_penalty_must_not_be_negative():
    with pytest.raises(ValueError, match="collision_penalty"):
        ExplorerConfig(collision_penalty=-1.0)


# ---- actions ---------------------------------------------------------------------------------


def test_action_space_three_sets_the_papers_presets():
    state = reset_at(jax.random.key(5), jnp.zeros(3), jnp.asarray(NO_BOXES))
    want = {0: (0.25, 0.25), 1: (-1.0, -1.0), 2: (-1.0, 0.0), 3: (0.0, -1.0), 7: (0.0, -1.0)}  # 7 clipped to 3
    for action, speeds in want.items():
        stepped = step(state, jnp.int32(action))
        np.testing.assert_array_equal(np.asarray(stepped.info.motors), speeds)
        np.testing.assert_array_equal(np.asarray(stepped.obs[0:2]), speeds)


def test_action_space_two_sets_forward_half_backward_and_one_wheel_turns():
    config = ExplorerConfig(action_space=2)
    got = [np.asarray(motor_command(config, jnp.zeros(2), jnp.int32(a))) for a in range(4)]
    np.testing.assert_array_equal(got, [(1.0, 1.0), (-0.5, -0.5), (0.0, 1.0), (1.0, 0.0)])
    assert PRESETS[2] == tuple(tuple(g) for g in np.asarray(got).tolist())


def test_action_space_one_changes_each_motor_by_a_tenth_and_clips():
    config = ExplorerConfig(action_space=1)
    motors = jnp.array([0.95, -0.3])
    got = np.asarray([motor_command(config, motors, jnp.int32(a)) for a in range(9)])
    left = np.array([0.85, 0.85, 0.85, 0.95, 0.95, 0.95, 1.0, 1.0, 1.0])
    right = np.array([-0.4, -0.3, -0.2] * 3)
    np.testing.assert_allclose(got, np.stack([left, right], -1), atol=1e-6)


def test_continuous_actions_set_the_speeds_clipped():
    got = motor_command(DRIVE.config, jnp.zeros(2), jnp.array([1.7, -0.4]))
    np.testing.assert_array_equal(np.asarray(got), np.array([1.0, -0.4], np.float32))


def test_specs_follow_the_action_space_and_history():
    assert BASE.spec.action == Discrete(4) and BASE.spec.obs_shape == (24,) and BASE.spec.max_steps == 600
    assert Explorer(ExplorerConfig(action_space=1)).spec.action == Discrete(9)
    assert DRIVE.spec.action == Box(low=(-1.0, -1.0), high=(1.0, 1.0)) and DRIVE.spec.obs_shape == (6,)
    assert DRIVE.spec.max_steps == 3000 and DRIVE.config.substeps == 1 and C.substeps == 5
    assert len(BASE.obs_names) == 24 and BASE.obs_names[8] == "tof1_t-1"


def test_registry_builds_it_and_the_config_is_validated():
    env = envs_mjx.make("explorer", action_space=2, history=1, control_hz=2.0)
    assert isinstance(env, Explorer) and env.spec.action == Discrete(4) and env.config.substeps == 25
    for bad in (dict(action_space=4), dict(control_hz=7.0), dict(reward="ratio"), dict(alpha=1.5),
                dict(contact_release_m=0.01), dict(pocket_prob=1.5), dict(pocket_min_m=0.1),
                dict(pocket_margin_m=0.05)):
        with pytest.raises(ValueError, match=f"explorer.{next(iter(bad))}"):
            ExplorerConfig(**bad)


# ---- rewards ---------------------------------------------------------------------------------


def numpy_sum_reward(tof, motors, alpha):
    total = motors[:, 0] + motors[:, 1]
    motion = np.array([t if t > 0 else 2 * t for t in total])
    return alpha * (2 * tof.min(axis=1) - 1) + (1 - alpha) * motion


def numpy_product_reward(tof, motors, alpha):
    motion = np.array([m1 * m2 if (m1 > 0 or m2 > 0) else -m1 * m2 for m1, m2 in motors])
    return alpha * (2 * tof.min(axis=1) - 1) + (1 - alpha) * motion


@pytest.mark.parametrize("alpha", [0.75, 0.9])
def test_rewards_match_the_papers_formulas(alpha):
    rng = np.random.default_rng(6)
    tof = rng.uniform(0, 1, (200, 4)).astype(np.float32)
    tof[:50, 2] = 1.0
    motors = rng.uniform(-1, 1, (200, 2)).astype(np.float32)
    motors[:20] = [[0.5, -0.5], [-0.5, 0.5], [-0.3, -0.6], [0.0, 0.0], [0.25, 0.25]] * 4  # the sign cases
    np.testing.assert_allclose(np.asarray(reward_sum(tof, motors, alpha)), numpy_sum_reward(tof, motors, alpha),
                               atol=1e-6)
    np.testing.assert_allclose(np.asarray(reward_product(tof, motors, alpha)),
                               numpy_product_reward(tof, motors, alpha), atol=1e-6)


def test_reward_cases_by_hand():
    """Open space: forward full 0.9 + 0.1 * 2; backing at full speed costs twice: 0.9 - 0.1 * 4."""
    open_space = np.ones((1, 4), np.float32)
    assert float(reward_sum(open_space, np.array([[1.0, 1.0]]), 0.9)[0]) == pytest.approx(1.1)
    assert float(reward_sum(open_space, np.array([[-1.0, -1.0]]), 0.9)[0]) == pytest.approx(0.5)
    spin = np.array([[1.0, -1.0]])
    assert float(reward_product(open_space, spin, 0.75)[0]) == pytest.approx(0.75 - 0.25)
    touching = np.array([[1.0, 0.0, 1.0, 1.0]], np.float32)
    assert float(reward_product(touching, np.array([[-1.0, -1.0]]), 0.75)[0]) == pytest.approx(-0.75 - 0.25)


def test_step_reward_is_the_configured_formula_of_the_new_frame():
    boxes = NO_BOXES.copy()
    boxes[0] = (0.25, -0.4, 0.5, 0.4)
    state = reset_at(jax.random.key(7), jnp.zeros(3), jnp.asarray(boxes))
    actions = jnp.asarray(np.resize([0, 0, 0, 0, 2, 1, 3, 0], KINEMATIC_STEPS), jnp.int32)
    _, (_, _, _, obs, reward) = base_roll(state, actions)
    obs, reward = np.asarray(obs), np.asarray(reward)
    np.testing.assert_allclose(reward, numpy_sum_reward(obs[:, 2:6], obs[:, 0:2], 0.9), atol=1e-6)
    assert np.min(obs[:, 2:6]) < 0.9  # the box came into range
    product = Explorer(dataclasses.replace(C, reward="product", alpha=0.75))
    np.testing.assert_allclose(np.asarray(product._reward(obs[:, 2:6], obs[:, 0:2])),
                               numpy_product_reward(obs[:, 2:6], obs[:, 0:2], 0.75), atol=1e-6)


# ---- observation history ---------------------------------------------------------------------


def test_history_stacks_the_last_four_frames_newest_first():
    boxes = NO_BOXES.copy()
    boxes[0] = (0.2, -0.4, 0.5, 0.4)
    first = reset_at(jax.random.key(8), jnp.zeros(3), jnp.asarray(boxes))
    frames = np.asarray(first.obs).reshape(4, 6)
    np.testing.assert_array_equal(frames, np.broadcast_to(frames[0], (4, 6)))  # filled with the first frame
    state, seen = first, [np.asarray(first.obs[0:6])]
    for action in (0, 0, 2):
        state = step(state, jnp.int32(action))
        seen.append(np.concatenate([np.asarray(state.info.motors),
                                    np.asarray(true_readings(state.info.pose[None], state.info.boxes[None]))[0]]))
    np.testing.assert_allclose(np.asarray(state.obs).reshape(4, 6), np.stack(seen[::-1]), atol=1e-6)
    assert not np.allclose(seen[1][2:], seen[2][2:])  # the frames differ, so the order is tested


# ---- episodes, rooms, batches ----------------------------------------------------------------


def test_rooms_are_drawn_from_the_key_clear_of_the_start():
    states = batched_reset(jax.random.split(jax.random.key(9), 256))
    boxes, poses = np.asarray(states.info.boxes), np.asarray(states.info.pose)
    assert np.all(boxes[..., 0:2] >= -H) and np.all(boxes[..., 2:4] <= H)
    assert np.all(boxes[..., 2:4] >= boxes[..., 0:2])
    gaps = np.asarray(batched_clearance(jnp.asarray(poses[:, 0:2]), jnp.asarray(boxes)))
    assert np.all(gaps >= C.start_clearance_m - 1e-6)
    real = np.any(boxes[..., 2:4] > boxes[..., 0:2], axis=-1)
    assert real.mean() > 0.99  # the empty fallback is rare
    again = batched_reset(jax.random.split(jax.random.key(9), 256))
    np.testing.assert_array_equal(np.asarray(again.info.boxes), boxes)
    assert len({tuple(b.ravel()) for b in boxes}) == 256  # a new room each episode


def test_reset_at_keeps_the_pose_and_draws_the_room_from_the_key():
    pose = jnp.array([0.3, -0.6, 2.0])
    one = drawn_reset_at(jax.random.key(10), pose)
    two = drawn_reset_at(jax.random.key(11), pose)
    np.testing.assert_allclose(np.asarray(one.info.pose), np.asarray(pose), atol=1e-6)
    assert not np.allclose(np.asarray(one.info.boxes), np.asarray(two.info.boxes))
    assert float(clearance(one.info.pose[0:2], one.info.boxes, H, R)) >= 0.0


def test_pocket_box_by_hand():
    # Bottom-right corner, the channel along the bottom wall: 0.4 m wide, the box 0.3 long and 0.15
    # thick, 0.05 from the right wall; the point 0.1 in from the right wall, centred across.
    box, point = jax.jit(pocket_box, static_argnums=0)(1.0, jnp.array([1.0, -1.0]), True, 0.4, 0.3, 0.15, 0.05, 0.1)
    np.testing.assert_allclose(np.asarray(box), [0.65, -0.6, 0.95, -0.45], atol=1e-6)
    np.testing.assert_allclose(np.asarray(point), [0.9, -0.8], atol=1e-6)
    # Top-left corner, the channel along the left wall: the same numbers with x and y swapped in role.
    box, point = jax.jit(pocket_box, static_argnums=0)(1.0, jnp.array([-1.0, 1.0]), False, 0.4, 0.3, 0.15, 0.05, 0.1)
    np.testing.assert_allclose(np.asarray(box), [-0.6, 0.65, -0.45, 0.95], atol=1e-6)
    np.testing.assert_allclose(np.asarray(point), [-0.8, 0.9], atol=1e-6)


def _dead_end(box, pose, c):
    """Whether `box` and the room's walls close an alcove round the disc at `pose` (numpy, both
    orientations tried): the box's near side in [pocket_min, pocket_max] from a wall the disc lies
    against, its end less than a diameter from the corner's other wall, the disc between that wall
    and the box's open end."""
    h = c.half_size_m
    for along in (0, 1):  # 0: the channel runs along x (a horizontal wall), 1: along y
        u_axis, v_axis = along, 1 - along
        su, sv = np.sign(pose[u_axis]), np.sign(pose[v_axis])
        lo_u, hi_u = sorted(h - su * box[[u_axis, u_axis + 2]])  # the box's distances from the closed end's wall
        lo_v, hi_v = sorted(h - sv * box[[v_axis, v_axis + 2]])  # ... from the channel's wall
        disc_u, disc_v = h - su * pose[u_axis], h - sv * pose[v_axis]
        if (c.pocket_min_m - 1e-5 <= lo_v <= c.pocket_max_m + 1e-5 and lo_u < 2 * c.robot_radius_m
                and abs(disc_v - 0.5 * lo_v) < 1e-5
                and c.robot_radius_m + c.pocket_margin_m - 1e-5 <= disc_u <= hi_u + 1e-5):
            return True
    return False


def test_pocket_resets_start_the_robot_in_a_dead_end_alcove():
    env = POCKETS
    states = pocket_batched_reset(jax.random.split(jax.random.key(13), 256))
    boxes, poses = np.asarray(states.info.boxes), np.asarray(states.info.pose)
    assert all(_dead_end(boxes[i, 0], poses[i], env.config) for i in range(256))
    gaps = np.asarray(batched_clearance(jnp.asarray(poses[:, 0:2]), jnp.asarray(boxes)))
    assert np.all(gaps >= env.config.pocket_margin_m - 1e-5)  # the start disc touches nothing
    assert np.all(np.abs(poses[:, 0:2]) <= H - R)
    assert len({(np.sign(x), np.sign(y)) for x, y, _ in poses}) == 4  # every corner occurs


def test_pocket_prob_zero_keeps_the_default_draws_and_reset_at_ignores_pockets():
    keys = jax.random.split(jax.random.key(14), 256)
    default = batched_reset(keys)
    # The same program as batched_reset's: the module's compilation cache serves it.
    off = jax.jit(jax.vmap(Explorer(dataclasses.replace(C, pocket_prob=0.0, pocket_min_m=0.3)).reset))(keys)
    for a, b in zip(jax.tree.leaves(default.info), jax.tree.leaves(off.info), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_array_equal(jax.random.key_data(default.key), jax.random.key_data(off.key))
    pose = jnp.array([0.3, -0.6, 2.0])
    np.testing.assert_array_equal(np.asarray(pocket_drawn_reset_at(keys[0], pose).info.boxes),
                                  np.asarray(drawn_reset_at(keys[0], pose).info.boxes))
    half = jax.jit(jax.vmap(Explorer(dataclasses.replace(C, pocket_prob=0.5)).reset))(jax.random.split(keys[1], 512))
    in_pocket = np.mean([_dead_end(b[0], p, C) for b, p in zip(np.asarray(half.info.boxes), np.asarray(half.info.pose),
                                                                strict=True)])
    assert 0.4 < in_pocket < 0.6


def test_bay_boxes_by_hand():
    # The bottom wall (corner (1, -1), along x): u = 1 - x from the right wall, v = y + 1 from the
    # bottom wall. Centre u = 0.8 (x = 0.2), 0.3 wide: the boxes' facing sides at x = 0.35 and 0.05.
    boxes, point = jax.jit(bay_boxes, static_argnums=0)(
        1.0, jnp.array([1.0, -1.0]), True, 0.8, 0.3, jnp.array([0.2, 0.1]), jnp.array([0.05, 0.1]),
        jnp.array([0.3, 0.35]), 0.12)
    np.testing.assert_allclose(np.asarray(boxes), [[0.35, -0.95, 0.55, -0.65], [-0.05, -0.9, 0.05, -0.55]], atol=1e-6)
    np.testing.assert_allclose(np.asarray(point), [0.2, -0.88], atol=1e-6)


BAYS = Explorer(dataclasses.replace(C, pocket_prob=1.0, pocket_bay_share=1.0))


def _bay(boxes, pose, c):
    """Whether boxes[0:2] and one wall close a bay round the disc at `pose` (numpy): both boxes less
    than a diameter from the wall the disc faces out from, their facing sides in [pocket_min,
    pocket_max] apart with the disc centred between them, and the disc no deeper than either box."""
    h, r = c.half_size_m, c.robot_radius_m
    for v_axis in (0, 1):
        u_axis, sv = 1 - v_axis, np.sign(pose[v_axis])
        near = h - sv * boxes[:2, [v_axis, v_axis + 2]]  # each box's distances from the wall
        gap, depth = near.min(axis=1), near.max(axis=1)
        lo, hi = sorted(boxes[:2, [u_axis, u_axis + 2]].tolist(), key=lambda s: s[0])
        facing = hi[0] - lo[1]
        disc_v = h - sv * pose[v_axis]
        if (np.all(gap < 2 * r) and c.pocket_min_m - 1e-5 <= facing <= c.pocket_max_m + 1e-5
                and abs(pose[u_axis] - 0.5 * (lo[1] + hi[0])) < 1e-5
                and r + c.pocket_margin_m - 1e-5 <= disc_v <= depth.min() + gap.min() + 1e-5):
            return True
    return False


def test_bay_resets_start_the_robot_between_two_boxes_at_a_wall():
    states = jax.jit(jax.vmap(BAYS.reset))(jax.random.split(jax.random.key(15), 256))
    boxes, poses = np.asarray(states.info.boxes), np.asarray(states.info.pose)
    assert all(_bay(boxes[i], poses[i], BAYS.config) for i in range(256))
    assert not any(_dead_end(boxes[i, 0], poses[i], BAYS.config) for i in range(256))
    gaps = np.asarray(batched_clearance(jnp.asarray(poses[:, 0:2]), jnp.asarray(boxes)))
    assert np.all(gaps >= BAYS.config.pocket_margin_m - 1e-5)  # the start disc touches nothing
    walls = {(int(np.argmax(np.abs(p[0:2]))), int(np.sign(p[np.argmax(np.abs(p[0:2]))]))) for p in poses}
    assert len(walls) == 4  # every wall occurs
    # A share of one half: about half the pocket resets are bays, the rest the corner alcoves.
    half = Explorer(dataclasses.replace(C, pocket_prob=1.0, pocket_bay_share=0.5))
    mixed = jax.jit(jax.vmap(half.reset))(jax.random.split(jax.random.key(16), 512))
    b, p = np.asarray(mixed.info.boxes), np.asarray(mixed.info.pose)
    kinds = [(_bay(b[i], p[i], C), _dead_end(b[i, 0], p[i], C)) for i in range(512)]
    assert all(bay != alcove for bay, alcove in kinds)
    assert 0.4 < np.mean([bay for bay, _ in kinds]) < 0.6
    with pytest.raises(ValueError, match="pocket_bay_share"):
        ExplorerConfig(pocket_bay_share=0.5, num_obstacles=1)


@pytest.fixture(scope="module")
def faulty_rollout():
    """32 noisy envs, every episode with a dusty sensor reading 0 half the time, 300 random steps
    through AutoReset with 10 s episodes (so each env resets 3 times)."""
    env = Explorer(dataclasses.replace(C, episode_s=10.0, sensor_noise_std=0.02, dusty_episode_prob=1.0,
                                       dusty_step_prob=0.5))
    wrapped = AutoReset(env)
    random = policies.make_random_policy(env.config)

    def run(key):
        key_reset, key_act = jax.random.split(key)
        state = jax.vmap(wrapped.reset)(jax.random.split(key_reset, 32))

        def body(s, k):
            s = jax.vmap(wrapped.step)(s, random(k, s.obs))
            gap = jax.vmap(clearance, (0, 0, None, None))(s.info.pose[:, 0:2], s.info.boxes, H, R)
            truth = jax.vmap(env.true_readings)(s.info.pose, s.info.boxes)
            return s, (s.obs, s.reward, gap, truth, s.info.dusty_sensor, s.metrics["done"], s.metrics["collisions"])

        return jax.lax.scan(body, state, jax.random.split(key_act, 300))[1]

    return tuple(np.asarray(x) for x in jax.jit(run)(jax.random.key(12)))


def test_batched_auto_reset_stays_finite_in_bounds_and_out_of_obstacles(faulty_rollout):
    obs, reward, gap, _, _, done, collisions = faulty_rollout
    assert np.all(np.isfinite(obs)) and np.all(np.isfinite(reward))
    assert np.all(np.abs(obs[..., 0::6]) <= 1) and np.all(np.abs(obs[..., 1::6]) <= 1)
    tof = obs.reshape(*obs.shape[:-1], 4, 6)[..., 2:6]
    assert np.all((tof >= 0) & (tof <= 1))
    assert np.all(gap >= -1e-6)  # the disc never overlaps a wall or a box
    assert np.all((reward >= -0.9 - 0.4 - 1e-6) & (reward <= 0.9 + 0.2 + 1e-6))
    np.testing.assert_array_equal(done.sum(axis=0), 3.0)
    assert collisions.max() > 0  # the random policy hits things, so the bound above is tested


def test_dusty_sensor_reads_zero_at_its_rate_and_noise_is_added(faulty_rollout):
    obs, _, _, truth, dusty, _, _ = faulty_rollout
    measured = obs[..., 2:6]
    assert np.all((dusty >= 0) & (dusty < 4))
    is_dusty = np.arange(4) == dusty[..., None]
    zero_rate = np.mean(measured[is_dusty] == 0.0)
    assert 0.4 < zero_rate < 0.6
    clean = ~is_dusty & (truth > 0.2) & (truth < 0.8)  # away from the clip at 0 and 1
    error = measured[clean] - truth[clean]
    assert abs(np.std(error) - 0.02) < 0.004 and abs(np.mean(error)) < 0.004


# ---- baseline policies -----------------------------------------------------------------------


def test_hand_coded_policy_drives_straight_in_the_open_and_turns_away_from_the_nearer_side():
    gains = policies.hand_coded_gains()
    obs = np.zeros((4, 6), np.float32)
    obs[:, 2:6] = [[1, 1, 1, 1], [0.3, 1, 1, 1], [1, 1, 1, 0.3], [1, 0.4, 0.4, 1]]
    speeds = np.asarray(policies.hand_coded_speeds(gains, jnp.asarray(obs)))
    np.testing.assert_allclose(speeds[0], [gains.cruise, gains.cruise])
    assert speeds[1, 0] > speeds[1, 1]  # obstacle on the left: turn right
    assert speeds[2, 0] < speeds[2, 1]  # on the right: turn left
    assert speeds[3].sum() < speeds[0].sum() and speeds[3, 0] > speeds[3, 1]  # head-on: slow, turn right


def test_nearest_action_maps_presets_to_themselves_and_deltas_towards_the_target():
    for space in (2, 3):
        config = ExplorerConfig(action_space=space)
        presets = jnp.asarray(PRESETS[space], jnp.float32)
        got = policies.nearest_action(config, presets, jnp.zeros((4, 2)))
        np.testing.assert_array_equal(np.asarray(got), np.arange(4))
    config = ExplorerConfig(action_space=1)
    got = policies.nearest_action(config, jnp.array([[1.0, -1.0], [0.5, 0.52], [0.0, 1.0]]),
                                  jnp.array([[0.0, 0.0], [0.5, 0.5], [1.0, 1.0]]))
    np.testing.assert_array_equal(np.asarray(got), [3 * 2 + 0, 3 * 1 + 1, 3 * 0 + 1])
    turning = policies.nearest_action(BASE.config, jnp.array([[1.0, 0.2], [0.2, 1.0]]), jnp.zeros((2, 2)))
    np.testing.assert_array_equal(np.asarray(turning), [3, 2])  # space 3 turns where the speeds curve


def test_random_policy_is_uniform_and_fresh_per_key():
    random = jax.jit(policies.make_random_policy(C))
    obs = jnp.zeros((4000, 24))
    first, second = np.asarray(random(jax.random.key(13), obs)), np.asarray(random(jax.random.key(14), obs))
    counts = np.bincount(first, minlength=4)
    assert counts.shape == (4,) and np.all(np.abs(counts - 1000) < 120)
    assert np.mean(first != second) > 0.6
    continuous = policies.make_random_policy(DRIVE.config)(jax.random.key(15), jnp.zeros((500, 6)))
    assert continuous.shape == (500, 2) and float(jnp.min(continuous)) >= -1 and float(jnp.max(continuous)) <= 1
    assert float(jnp.min(continuous)) < -0.9 and float(jnp.max(continuous)) > 0.9


BASELINE_ROOMS = 16
BASELINE_MINUTES = 3.0


def _collisions_and_reward(env: Explorer, policy, params_per_step, key):
    """Collisions per minute and mean reward per step of `policy` over BASELINE_ROOMS x BASELINE_MINUTES."""
    env = Explorer(dataclasses.replace(env.config, episode_s=60.0))
    wrapped = AutoReset(env)
    steps = int(round(BASELINE_MINUTES * 60 * env.config.control_hz))

    def run(key):
        key_reset, key_act = jax.random.split(key)
        state = jax.vmap(wrapped.reset)(jax.random.split(key_reset, BASELINE_ROOMS))

        def body(s, k):
            s = jax.vmap(wrapped.step)(s, policy(params_per_step(k), s.obs))
            # metrics["collisions"] is the episode's count; at an episode's last step it is the total.
            return s, (s.metrics["collisions"] * s.metrics["done"], s.reward)

        ended, reward = jax.lax.scan(body, state, jax.random.split(key_act, steps))[1]
        return jnp.sum(ended) / (BASELINE_ROOMS * BASELINE_MINUTES), jnp.mean(reward)

    rate, reward = jax.jit(run)(key)
    return float(rate), float(reward)


@pytest.fixture(scope="module")
def baselines():
    gains = policies.hand_coded_gains()
    hand = _collisions_and_reward(DRIVE, policies.make_hand_coded_policy(DRIVE.config), lambda k: gains,
                                  jax.random.key(16))
    random = _collisions_and_reward(BASE, policies.make_random_policy(C), lambda k: k, jax.random.key(16))
    return hand, random


def test_hand_coded_policy_at_50_hz_collides_far_less_than_random(baselines):
    """Measured (16 rooms x 3 min, keys 16, 17, 18): hand-coded at 50 Hz 0.15, 0.21, 0.10 collisions
    per minute; random in action space 3 at 10 Hz 25.9, 27.3, 26.6."""
    (hand_rate, _), (random_rate, _) = baselines
    assert random_rate > 15.0
    assert hand_rate < 0.5
    assert random_rate > 30 * max(hand_rate, 0.1)


def test_hand_coded_policy_at_50_hz_earns_more_reward_than_random(baselines):
    """Measured, as above: ToF sum reward per step (alpha 0.9) 0.82, 0.72, 0.86 hand-coded against
    0.31, 0.30, 0.32 random."""
    (_, hand_reward), (_, random_reward) = baselines
    assert hand_reward > 0.6 and hand_reward > random_reward + 0.25


# ---- the experiments and the paper's evaluation protocol ---------------------------------------

EXPERIMENTS = ("explorer_dqn", "explorer_dqn_space1", "explorer_dqn_space2", "explorer_dqn_h1",
               "explorer_dqn_imitation")


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_experiment_configs_load_and_build_the_explorer(name):
    from jaxrl_robots import config

    cfg = config.load(f"experiments/{name}.toml")
    env = envs_mjx.make(cfg.env.name, **cfg.env_params)
    assert isinstance(env, Explorer) and env.config.alpha == 0.9 and env.config.control_hz == 10.0
    assert env.config.action_space == {"explorer_dqn_space1": 1, "explorer_dqn_space2": 2}.get(name, 3)
    assert env.config.history == (1 if name == "explorer_dqn_h1" else 4)
    assert (cfg.imitation.steps > 0) == (name == "explorer_dqn_imitation")


def test_pockets_experiment_is_the_h16_headline_plus_pocket_rooms_and_the_last_chunk():
    from jaxrl_robots import config

    pockets = config.load("experiments/explorer_dqn_pockets.toml")
    h16 = config.load("experiments/explorer_dqn_h16.toml")
    assert pockets.env_params == {**h16.env_params, "pocket_prob": 0.5}
    assert not pockets.train.keep_best and h16.train.keep_best
    assert dataclasses.replace(pockets, env=h16.env, train=h16.train) == h16
    assert dataclasses.replace(pockets.train, keep_best=True) == h16.train
    assert envs_mjx.make(pockets.env.name, **pockets.env_params).config.pocket_prob == 0.5


def test_demonstration_policy_is_the_hand_coded_policy_in_the_action_space():
    obs = jnp.asarray(np.random.default_rng(5).uniform(0, 1, (64, 24)), jnp.float32)
    hand_coded, demonstration = policies.make_hand_coded_policy(C), BASE.demonstration_policy()
    want, got = jax.jit(lambda o: (hand_coded(policies.hand_coded_gains(), o), demonstration(o)))(obs)
    np.testing.assert_array_equal(np.asarray(got), np.asarray(want))


def test_start_poses_leave_room_for_the_robot_and_its_clearance():
    from envs_mjx.explorer import START_POSES

    assert len(START_POSES) == 5
    for x, y, _ in START_POSES:
        assert max(abs(x), abs(y)) <= H - R - C.start_clearance_m


@pytest.fixture(scope="module")
def small_protocol():
    """The protocol on 2 rooms per start pose, half a minute each: hand-coded and random, key 20.

    Both policies run through one compiled trials program whose params carry a flag picking the
    policy's action (the other's is computed and dropped), so the env's roll-out compiles once;
    each policy's trials are the ones `run_trials` gives it alone."""
    from experiments import explorer_protocol as protocol

    (hand, gains), (random, random_params) = protocol.hand_coded(BASE), protocol.random_policy(BASE)

    def either(params, key, obs):
        use_hand, hand_params = params
        return jnp.where(use_hand, hand(hand_params, key, obs), random(random_params, key, obs))

    trials = jax.jit(protocol.make_trials(BASE, either, rooms=2, minutes=0.5))
    out = {}
    for name, use_hand in (("hand_coded", True), ("random", False)):
        got = jax.device_get(trials((jnp.asarray(use_hand), gains), jax.random.key(20)))
        out[name] = protocol.Trials(**{k: np.asarray(v) for k, v in got.items()})
    return protocol, out


def test_protocol_runs_every_policy_from_the_start_poses_in_the_same_rooms(small_protocol):
    from envs_mjx.explorer import START_POSES

    _, trials = small_protocol
    hand, random = trials["hand_coded"], trials["random"]
    assert hand.reward_per_step.shape == (5, 2) and hand.positions.shape == (5, 2, 301, 2)
    np.testing.assert_array_equal(hand.boxes, random.boxes)
    np.testing.assert_allclose(hand.positions[:, 0, 0], np.asarray(START_POSES)[:, 0:2], atol=1e-6)
    assert not np.array_equal(hand.boxes[:, 0], hand.boxes[:, 1])  # two rooms, not one twice


def test_protocol_orders_hand_coded_above_random(small_protocol):
    """Measured (key 20, 5 poses x 2 rooms x 30 s): hand-coded 0.80 reward per step, 0 collisions
    per minute, no contact; random 0.29, 27 per minute, in contact 45 % of its steps, 21 % blind
    (pressed with all four readings at 1: backed into something, the paper's reward hack)."""
    protocol, trials = small_protocol
    hand, random = (protocol.summarise(trials[name], minutes=0.5) for name in ("hand_coded", "random"))
    for s in (hand, random):
        assert all(np.isfinite(s[k]) for k in ("reward_per_step", "collisions_per_min", "contact_fraction"))
    assert hand["reward_per_step"] > random["reward_per_step"] + 0.3
    assert hand["collisions_per_min"] < 1.0 < 10.0 < random["collisions_per_min"]
    assert random["blind_contact_fraction"] > 0.1 and hand["blind_contact_fraction"] < 0.05


def test_wedge_report_counts_a_synthetic_wedge_by_hand():
    from experiments import explorer_wedge

    steps = explorer_wedge.STEPS
    obs = np.ones((steps, 12), np.float32)
    coll = np.zeros(steps, np.int32)
    coll[100:] += 1  # collisions start at steps 100 and 200, both on a left turn (action 2)
    coll[200:] += 1
    actions = np.zeros(steps, np.int32)
    actions[[100, 200]] = 2
    q = np.zeros((steps, 4), np.float32)
    q[:, 0] = 3.0  # Q(forward) = 3, the others 0: spread 3; Q of the taken action 3, or 0 on the turns
    q[[100, 200], 2] = 3.0
    pose = np.zeros((steps, 3), np.float32)
    o = {"obs": obs, "q": q, "a": actions, "pose": pose, "coll": coll, "r": np.zeros(steps, np.float32)}
    report = explorer_wedge.wedge_report(o, penalty=5.0, gamma=0.5, bank=np.zeros((4, 12), np.float32))
    assert report["collisions"] == 2 and report["wedge_steps"] == [100, 200]
    assert report["colliding_actions"] == {"F": 0, "B": 0, "L": 2, "R": 0}
    # Realised return with only the two penalties: -5 at steps 100 and 200, discounted by 0.5.
    ret = np.array([-5.0 * (0.5 ** (100 - t) if t <= 100 else 0.0) - 5.0 * 0.5 ** (200 - t) for t in range(100, 201)])
    assert report["realised_return_in_wedge"] == pytest.approx(ret.mean(), rel=1e-6)
    assert report["q_taken_in_wedge"] == pytest.approx(3.0) and report["q_spread_in_wedge_median"] == pytest.approx(3.0)
    # Every wedge window is the same and so is every position: pairs, none apart; the bank is sqrt(12) away.
    assert report["same_window_pairs"] == 101 * 100 // 2 and report["same_window_pairs_positions_apart"] == 0
    assert report["nearest_free_window_l2_median"] == pytest.approx(np.sqrt(12.0))
