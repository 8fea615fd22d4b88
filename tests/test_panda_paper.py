"""The Panda task's settings for the co-author's setting (`experiments/panda_ddqn_paper.toml`):
a joint box with a held joint, blocked out-of-box steps, lattice targets, home or carried-over
starts, and frame 7's origin as the reached point. References: a search over 5-degree steps for
each lattice target, the product-of-exponentials model of tests/test_panda.py for frame 7."""

import dataclasses
import heapq

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_panda import _poe_flange

from envs_mjx import panda
from envs_mjx.core import AutoReset
from jaxrl_robots import config
from jaxrl_robots.run import build

LOW = (-50.0, -10.0, -50.0, -95.0, -50.0, 90.0)
HIGH = (50.0, 90.0, 50.0, -5.0, 50.0, 90.0)
HOME = (0.0, 40.0, 0.0, -40.0, 0.0, 90.0)
PAPER = panda.PandaReachConfig(omega_deg=5.0, tolerance_m=0.06, timeout_steps=500, joint_low_deg=LOW,
                               joint_high_deg=HIGH, leave_box="block", targets="lattice", home_deg=HOME,
                               start="carry", min_target_distance_m=0.06)
ENV = panda.PandaReach(PAPER)
OMEGA_RAD = float(np.deg2rad(5.0))


def _with_target(state, q6_deg, target):
    q = jnp.asarray(np.deg2rad(np.append(np.asarray(q6_deg, np.float64), 0.0)), jnp.float32)
    return dataclasses.replace(state, physics=q, info=panda.ReachInfo(target=jnp.asarray(target, jnp.float32),
                                                                      steps=jnp.zeros((), jnp.int32)))


def test_experiment_file_sets_this_env():
    cfg = config.load("experiments/panda_ddqn_paper.toml")
    trainer, _ = build(cfg)
    assert trainer.env.env.config == PAPER


def test_lattice_candidates_lie_on_the_five_degree_lattice_of_the_box():
    keys = jax.random.split(jax.random.key(0), 64)
    q = jax.vmap(lambda k: ENV.target_candidates(k, ENV._home_pose()))(keys).reshape(-1, 7)
    q_deg = np.rad2deg(np.asarray(q, np.float64))
    steps = (q_deg[:, :6] - np.asarray(LOW)) / 5.0
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-4)
    assert np.all(q_deg[:, :6] >= np.asarray(LOW) - 1e-4) and np.all(q_deg[:, :6] <= np.asarray(HIGH) + 1e-4)
    np.testing.assert_allclose(q_deg[:, 5], 90.0, atol=1e-4)
    np.testing.assert_array_equal(q_deg[:, 6], 0.0)
    for joint in range(5):  # both ends of each box are drawn: the lattice spans it
        assert np.isclose(q_deg[:, joint].min(), LOW[joint], atol=1e-4)
        assert np.isclose(q_deg[:, joint].max(), HIGH[joint], atol=1e-4)


def _search_actions(start_deg, goal_deg) -> list[int]:
    """A* search over 5-degree steps of joints 1-5 inside the box, from the start to the goal pose
    (lattice units; the heuristic, the L1 distance, is admissible): the env's action indices."""
    start, goal = tuple(round(v / 5) for v in start_deg[:5]), tuple(round(v / 5) for v in goal_deg[:5])
    low, high = [round(v / 5) for v in LOW[:5]], [round(v / 5) for v in HIGH[:5]]
    distance = lambda node: sum(abs(n - g) for n, g in zip(node, goal, strict=True))  # noqa: E731
    parent, cost, frontier = {start: None}, {start: 0}, [(distance(start), start)]
    while frontier:
        _, node = heapq.heappop(frontier)
        if node == goal:
            break
        for action in range(10):
            joint, sign = action // 2, 1 - 2 * (action % 2)
            child = tuple(v + sign if j == joint else v for j, v in enumerate(node))
            if low[joint] <= child[joint] <= high[joint] and cost[node] + 1 < cost.get(child, np.inf):
                parent[child], cost[child] = (node, action), cost[node] + 1
                heapq.heappush(frontier, (cost[child] + distance(child), child))
    assert goal in parent, "no path"
    actions, node = [], goal
    while parent[node] is not None:
        node, action = parent[node]
        actions.append(action)
    return actions[::-1]


@pytest.mark.parametrize("seed", range(4))
def test_reset_targets_are_reached_exactly_by_five_degree_steps(seed):
    key = jax.random.key(seed)
    state = ENV.reset(key)
    # The target is the reached point of one of the candidates of `_start`'s target key.
    key_target, _ = jax.random.split(jax.random.split(key)[1])
    candidates = np.asarray(ENV.target_candidates(key_target, state.physics))
    reached = np.asarray(ENV.reached(jnp.asarray(candidates)))
    index = int(np.argmin(np.linalg.norm(reached - np.asarray(state.info.target), axis=-1)))
    np.testing.assert_array_equal(reached[index], state.info.target)
    goal_deg = np.rad2deg(candidates[index].astype(np.float64))
    actions = _search_actions(np.asarray(HOME), goal_deg)

    def body(s, action):
        s = ENV.step(s, action)
        return s, (s.physics, s.reward)

    start_q = np.asarray(state.physics)
    state, (poses, rewards) = jax.jit(lambda s, a: jax.lax.scan(body, s, a))(state, jnp.asarray(actions, jnp.int32))
    moved = np.abs(np.diff(np.concatenate([start_q[None], np.asarray(poses)]), axis=0)).sum(axis=-1)
    np.testing.assert_allclose(moved, OMEGA_RAD, atol=1e-6)  # no step was blocked
    assert float(state.metrics["distance_m"]) <= 1e-5  # the goal pose's reached point, to float32
    assert np.any(np.asarray(rewards) == 1.0)  # the env said so on the way


def test_reset_target_is_at_least_one_tolerance_from_the_start():
    states = jax.vmap(ENV.reset)(jax.random.split(jax.random.key(1), 256))
    np.testing.assert_allclose(np.rad2deg(np.asarray(states.physics[:, :6], np.float64)), np.tile(HOME, (256, 1)),
                               atol=1e-4)
    assert np.all(np.asarray(states.metrics["distance_m"]) >= 0.06)


@pytest.mark.parametrize("q6_deg, action", [
    ((50.0, 40.0, 0.0, -40.0, 0.0, 90.0), 0),  # joint 1 at its upper limit, +5
    ((0.0, -10.0, 0.0, -40.0, 0.0, 90.0), 3),  # joint 2 at its lower limit, -5
    ((0.0, 40.0, 0.0, -5.0, 0.0, 90.0), 6),  # joint 4 at its upper limit, +5
    (HOME, 10),  # joint 6 is held: both of its actions are blocked
    (HOME, 11),
])
def test_blocked_step_leaves_q_unchanged_and_goes_on(q6_deg, action):
    state = _with_target(ENV.reset(jax.random.key(0)), q6_deg, [0.5, 0.5, 0.5])
    after = ENV.step(state, jnp.int32(action))
    np.testing.assert_array_equal(after.physics, state.physics)
    assert not bool(after.terminated) and not bool(after.truncated) and float(after.reward) == 0.0
    assert int(after.info.steps) == 1


def test_leave_box_fail_ends_a_step_out_of_the_box_as_a_failure():
    env = panda.PandaReach(dataclasses.replace(PAPER, leave_box="fail"))
    state = _with_target(env.reset(jax.random.key(0)), (50.0, 40.0, 0.0, -40.0, 0.0, 90.0), [0.5, 0.5, 0.5])
    after = env.step(state, jnp.int32(0))
    assert bool(after.terminated) and float(after.reward) == -1.0


def test_step_inside_the_box_moves_one_joint_by_five_degrees():
    state = _with_target(ENV.reset(jax.random.key(0)), HOME, [0.5, 0.5, 0.5])
    after = ENV.step(state, jnp.int32(2))
    np.testing.assert_allclose(np.asarray(after.physics - state.physics), [0, OMEGA_RAD, 0, 0, 0, 0, 0], atol=1e-7)


@pytest.mark.parametrize("start", ["home", "carry"])
def test_next_episode_starts_home_or_from_the_last_pose(start):
    env = AutoReset(panda.PandaReach(dataclasses.replace(PAPER, start=start, timeout_steps=2)))
    state = env.reset(jax.random.key(0))
    state = env.step(state, jnp.int32(0))
    state = env.step(state, jnp.int32(0))  # timeout: a new episode
    assert float(state.metrics["done"]) == 1.0
    home = np.deg2rad(np.append(HOME, 0.0))
    expected = home if start == "home" else home + 2 * OMEGA_RAD * np.eye(7)[0]
    np.testing.assert_allclose(np.asarray(state.physics), expected, atol=1e-6)


@pytest.mark.parametrize("q", np.random.default_rng(3).uniform(-np.pi, np.pi, size=(8, 7)).round(6).tolist(), ids=str)
def test_frame7_point_matches_product_of_exponentials(q):
    q = np.asarray(q)
    expected = (_poe_flange(q) @ np.array([0.0, 0.0, -panda.FLANGE_D_M, 1.0]))[:3]  # back along the flange z axis
    np.testing.assert_allclose(np.asarray(panda.forward_kinematics(jnp.asarray(q, jnp.float32), 0.0)), expected,
                               atol=1e-5)
    env = panda.PandaReach(dataclasses.replace(PAPER, reached_point="frame7"))
    np.testing.assert_allclose(np.asarray(env.reached(jnp.asarray(q, jnp.float32))), expected, atol=1e-5)


def test_frame7_point_at_zero_is_above_the_flange():
    # At q = 0 the flange faces down (z axis flipped, tests/test_panda.py), so frame 7's origin is 0.107 m above it.
    np.testing.assert_allclose(np.asarray(panda.forward_kinematics(jnp.zeros(7), 0.0)), [0.088, 0.0, 1.033], atol=1e-6)


@pytest.mark.parametrize("overrides, message", [
    ({"joint_low_deg": (0.0,) * 5}, "6 values"),
    ({"joint_low_deg": (60.0,) * 6}, "<= joint_high_deg"),
    ({"start": "home", "home_deg": ()}, "needs home_deg"),
    ({"home_deg": (0.0, 95.0, 0.0, -40.0, 0.0, 90.0)}, "in the joint box"),
    ({"leave_box": "clip"}, "leave_box"),
    ({"targets": "grid"}, "targets"),
    ({"reached_point": "tcp"}, "reached_point"),
])
def test_bad_settings_are_refused_with_the_field_named(overrides, message):
    with pytest.raises(ValueError, match=message):
        dataclasses.replace(PAPER, **overrides)


def test_toml_lists_become_tuples_so_the_env_hashes():
    env = panda.PandaReach(panda.PandaReachConfig(joint_low_deg=list(LOW), joint_high_deg=list(HIGH)))
    assert env.config.joint_low_deg == LOW and hash(env) is not None
