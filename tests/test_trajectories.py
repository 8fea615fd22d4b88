"""Curves and path metrics of the spherical robot (seeds/002): random curves against independent numpy
checks (closure, no self-intersection by a parametric segment test, lengths of Table 1, equal spacing,
the rejection loop against a Python loop), the classic curves' lengths of Table 2, `track` and
`nearest_segment` against a brute-force numpy search, walks along the curve (no jump at the
lemniscate's crossing, %path of a lap and of half a lap), and Error (5.1) of a path at a constant
offset, random rectangles' corners and spacing. Everything under jax.jit and jax.vmap; few compiled shapes.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs_mjx import trajectories as T

N = T.NUM_POINTS
NUM_CURVES = 200
WINDOW = 5
TABLE_1_LENGTHS_M = (13.007, 14.148, 14.246, 14.263, 13.891, 13.576, 12.92, 13.111, 12.998, 13.496)

random_curves = jax.jit(jax.vmap(T.random_curve))
track = jax.jit(jax.vmap(T.track, in_axes=(None, 0, 0, None)), static_argnums=3)
nearest = jax.jit(jax.vmap(T.nearest_segment, in_axes=(None, 0)))
self_intersects = jax.jit(jax.vmap(T.self_intersects))
classic_curves = jax.jit(T.classic_curves)


@pytest.fixture(scope="module")
def curves() -> np.ndarray:
    return np.asarray(random_curves(jax.random.split(jax.random.key(0), NUM_CURVES)))


def _cross(u, v):
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def numpy_self_intersects(points: np.ndarray) -> bool:
    """Any two non-adjacent segments meet: solve p + t r = q + u s for every pair, float64."""
    p = points.astype(np.float64)
    r = np.roll(p, -1, axis=0) - p
    n = len(p)
    denom = _cross(r[:, None], r[None, :])
    qp = p[None, :] - p[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = _cross(qp, r[None, :]) / denom
        u = _cross(qp, r[:, None]) / denom
    meet = (denom != 0) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
    gap = np.abs(np.arange(n)[:, None] - np.arange(n)[None, :])
    return bool(np.any(meet & (gap > 1) & (gap < n - 1)))


def numpy_nearest(curve: np.ndarray, position: np.ndarray) -> np.ndarray:
    """Distance from a point to every segment of the closed polygon, (n,) float64."""
    a = curve.astype(np.float64)
    d = np.roll(a, -1, axis=0) - a
    along = np.clip(np.sum((position - a) * d, axis=-1) / np.sum(d * d, axis=-1), 0.0, 1.0)
    return np.linalg.norm(position - (a + along[:, None] * d), axis=-1)


def walk(curve: np.ndarray, start: int, segments: int, per_segment: int, offset_m: float = 0.0) -> np.ndarray:
    """Positions along the curve from point `start`, per_segment a segment, ending on a point; (K, 2).

    offset_m moves each one along its segment's left normal.
    """
    steps = np.arange(segments * per_segment + 1)
    segment, fraction = (start + steps // per_segment) % len(curve), (steps % per_segment) / per_segment
    a, b = curve[segment], curve[(segment + 1) % len(curve)]
    positions = ((1 - fraction)[:, None] * a + fraction[:, None] * b).astype(np.float32)
    normal = (b - a) @ np.array([[0.0, 1.0], [-1.0, 0.0]])
    return positions + offset_m * normal / np.linalg.norm(normal, axis=-1, keepdims=True)


@jax.jit
def follow(curve, positions, start):
    """Track a walk from segment `start`: per step the segment, h_e and the points passed so far."""

    def body(carry, position):
        segment, advanced = carry
        new_segment, distance = T.track(curve, position, segment, WINDOW)
        advanced = advanced + T.segments_advanced(segment, new_segment, distance, curve.shape[0])
        return (new_segment, advanced), (new_segment, distance, T.passed_points(advanced, curve.shape[0]))

    _, out = jax.lax.scan(body, (start, jnp.zeros((), jnp.int32)), positions)
    return out


def test_random_curves_are_closed_polygons_of_100_points(curves):
    assert curves.shape == (NUM_CURVES, N, 2) and curves.dtype == np.float32
    assert np.all(np.isfinite(curves))
    chords = np.linalg.norm(np.roll(curves, -1, axis=1) - curves, axis=-1)
    # The first point is not repeated: the closing segment is an ordinary one.
    assert np.all(chords > 0.1)
    np.testing.assert_allclose(chords[:, -1], chords.mean(axis=1), rtol=0.02)


def test_random_curves_do_not_cross_themselves(curves):
    assert not any(numpy_self_intersects(c) for c in curves)
    assert not np.any(np.asarray(self_intersects(curves)))


def test_self_intersection_check_matches_numpy_reference():
    rng = np.random.default_rng(1)
    points = rng.uniform(-1, 1, (300, 12, 2)).astype(np.float32)
    # Half of them sorted by angle about the origin: star-shaped, hence simple polygons.
    angle = np.arctan2(points[:150, :, 1], points[:150, :, 0])
    points[:150] = np.take_along_axis(points[:150], np.argsort(angle, axis=1)[:, :, None], axis=1)
    expected = np.array([numpy_self_intersects(p) for p in points])
    assert 50 < expected.sum() < 250
    np.testing.assert_array_equal(np.asarray(self_intersects(jnp.asarray(points))), expected)


def test_random_curve_lengths_cover_table_1(curves):
    lengths = np.asarray(jax.vmap(T.curve_length)(curves))
    assert lengths.min() >= 12.5 and lengths.max() <= 14.6
    assert 12.9 <= lengths.mean() <= 14.3
    assert abs(lengths.mean() - np.mean(TABLE_1_LENGTHS_M)) < 0.15
    assert 0.2 < lengths.std() < 0.6  # Table 1: 0.54 over ten curves


def test_random_curves_are_evenly_spaced_smooth_and_star_shaped(curves):
    chords = np.linalg.norm(np.roll(curves, -1, axis=1) - curves, axis=-1)
    np.testing.assert_allclose(chords / chords.mean(axis=1, keepdims=True), 1.0, rtol=0.02)
    assert np.abs(np.asarray(jax.vmap(T.curvature)(curves))).max() <= 2.5
    # Clockwise about the origin at every step, as eq. (4.6) with r > 0: star-shaped.
    assert np.all(_cross(curves, np.roll(curves, -1, axis=1)) < 0)
    assert np.linalg.norm(curves, axis=-1).min() >= 0.5


def test_random_curve_is_a_function_of_its_key(curves):
    """One key's curve drawn alone, and the same keys in another order, give the batch's curves: a
    curve depends on its key, not on the batch (vmap's rejection loop) nor its place in it."""
    keys = jax.random.split(jax.random.key(0), NUM_CURVES)
    np.testing.assert_allclose(np.asarray(jax.jit(T.random_curve)(keys[3])), curves[3], atol=1e-5)
    order = np.roll(np.arange(NUM_CURVES), -3)
    shuffled = np.asarray(random_curves(keys[order]))
    np.testing.assert_allclose(shuffled[0], curves[3], atol=1e-5)
    np.testing.assert_allclose(shuffled, curves[order], atol=1e-5)
    assert np.abs(curves[0] - curves[1]).max() > 0.1


@jax.jit
def random_curves_within(keys, low_m, high_m, max_draws):
    """`random_curve` of keys (6,) with the length bounds and the draw limit as arguments: the
    rejection tests below share this one compiled program."""
    config = dataclasses.replace(T.RandomCurveConfig(), length_bounds_m=(low_m, high_m), max_draws=max_draws)
    return jax.vmap(lambda k: T.random_curve(k, N, config))(keys)


def test_rejection_loop_matches_a_python_loop_over_draws():
    config = dataclasses.replace(T.RandomCurveConfig(), length_bounds_m=(13.8, 14.0))
    keys = jax.random.split(jax.random.key(2), 6)
    got = np.asarray(random_curves_within(keys, 13.8, 14.0, config.max_draws))
    draw = jax.jit(lambda k: (lambda c: (c, T.curve_accepted(c, config)))(T.draw_curve(k, N, config)))
    draws = []
    for i, key in enumerate(keys):
        for attempt in range(config.max_draws):
            curve, accepted = draw(jax.random.fold_in(key, attempt))
            if accepted:
                break
        draws.append(attempt + 1)
        np.testing.assert_allclose(got[i], np.asarray(curve), atol=1e-5)
        assert 13.8 <= float(T.curve_length(got[i])) <= 14.0
    assert max(draws) > 1  # the loop did redraw


def test_impossible_bounds_give_the_circle():
    curves = random_curves_within(jax.random.split(jax.random.key(3), 6), 1.0, 2.0, 3)
    np.testing.assert_allclose(np.linalg.norm(np.asarray(curves), axis=-1), 2.0, rtol=1e-6)


@pytest.mark.parametrize("name, length_m", [("rectangle", 7.0), ("circle", 12.564), ("lemniscate", 13.627)])
def test_classic_curve_lengths_match_table_2(name, length_m):
    curve = np.asarray(classic_curves()[name])
    assert curve.shape == (N, 2) and curve.dtype == np.float32
    assert abs(float(T.curve_length(curve)) - length_m) < 1e-3
    chords = np.linalg.norm(np.roll(curve, -1, axis=0) - curve, axis=-1)
    np.testing.assert_allclose(chords, length_m / N, rtol=2e-3)


def test_rectangle_corners_are_points_and_lemniscate_crosses_at_points():
    curves = classic_curves()
    rectangle = np.asarray(curves["rectangle"])
    np.testing.assert_allclose(
        rectangle[[0, 30, 50, 80]], [[-1.05, 0.7], [1.05, 0.7], [1.05, -0.7], [-1.05, -0.7]], atol=1e-6
    )
    lemniscate = np.asarray(curves["lemniscate"])
    np.testing.assert_allclose(lemniscate[[25, 75]], 0.0, atol=1e-5)
    # (x^2 + y^2)^2 = a^2 (x^2 - y^2), a the right tip's x.
    x, y, a = lemniscate[:, 0], lemniscate[:, 1], lemniscate[0, 0]
    np.testing.assert_allclose((x**2 + y**2) ** 2, a**2 * (x**2 - y**2), atol=1e-4)


random_rectangles = jax.jit(jax.vmap(T.random_rectangle))


def test_random_rectangles_have_four_right_corners_that_are_points():
    rectangles = np.asarray(random_rectangles(jax.random.split(jax.random.key(1), 64)), np.float64)
    assert rectangles.shape == (64, N, 2)
    edge = np.roll(rectangles, -1, axis=1) - rectangles
    spacing = np.linalg.norm(edge, axis=-1)
    np.testing.assert_allclose(spacing, np.broadcast_to(spacing[:, :1], spacing.shape), rtol=1e-4)  # evenly spaced
    low, high = T.RANDOM_RECTANGLE_SPACING_M
    assert np.all((spacing[:, 0] >= low - 1e-6) & (spacing[:, 0] <= high + 1e-6))
    # Turning angle at each point (edge before to edge after): -90 deg at exactly 4 points, 0 elsewhere.
    before = np.roll(edge, 1, axis=1)
    turn = np.arctan2(_cross(before, edge), np.sum(before * edge, axis=-1))
    corners = np.abs(turn) > 1e-3
    assert np.all(corners.sum(axis=1) == 4)
    np.testing.assert_allclose(turn[corners], -np.pi / 2, atol=1e-3)  # clockwise, right angles
    np.testing.assert_allclose(turn[~corners], 0.0, atol=1e-3)
    for rectangle, is_corner in zip(rectangles, corners, strict=True):
        index = np.flatnonzero(is_corner)
        assert index[0] == 0 and index[2] == N // 2 and index[3] - index[2] == index[1]  # opposite sides equal
        assert T.RANDOM_RECTANGLE_MIN_SIDE_POINTS <= index[1] <= N // 2 - T.RANDOM_RECTANGLE_MIN_SIDE_POINTS
        np.testing.assert_allclose(rectangle[index].mean(axis=0), 0.0, atol=1e-5)  # centred
    # The draws differ in shape and orientation.
    first_side = edge[:, 0]
    assert np.ptp(np.arctan2(first_side[:, 1], first_side[:, 0])) > np.pi
    assert len({int(np.flatnonzero(c)[1]) for c in corners}) > 10


def test_segment_projection_on_a_square():
    square = jnp.asarray([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    project = jax.jit(jax.vmap(T.segment_projection, in_axes=(None, 0, 0)))
    positions = jnp.asarray([[0.25, -0.5], [2.0, 0.5], [-1.0, 2.0], [0.0, 0.5], [0.5, 0.5]])
    segments = jnp.asarray([0, 1, 2, 3, 7])  # 7 is segment 3 (mod 4)
    distance, along = map(np.asarray, project(square, positions, segments))
    np.testing.assert_allclose(distance, [0.5, 1.0, np.sqrt(2.0), 0.0, 0.5], atol=1e-6)
    np.testing.assert_allclose(along, [0.25, 0.5, 1.0, 0.5, 0.5], atol=1e-6)


def test_track_and_nearest_segment_match_brute_force_near_the_curve(curves):
    rng = np.random.default_rng(4)
    for curve in curves[:5]:
        positions = walk(curve, 0, N, 3) + rng.uniform(-0.05, 0.05, (3 * N + 1, 2)).astype(np.float32)
        brute = np.stack([numpy_nearest(curve, p) for p in positions])
        best = np.argmin(brute, axis=1)
        hint = (best - rng.integers(0, WINDOW + 1, len(best))) % N
        segment, distance = map(
            np.asarray, track(jnp.asarray(curve), jnp.asarray(positions), jnp.asarray(hint), WINDOW)
        )
        np.testing.assert_allclose(distance, brute.min(axis=1), atol=1e-5)
        unique = np.sort(brute, axis=1)[:, 1] - brute.min(axis=1) > 1e-4
        np.testing.assert_array_equal(segment[unique], best[unique])
        global_segment, global_distance = map(np.asarray, nearest(jnp.asarray(curve), jnp.asarray(positions)))
        np.testing.assert_allclose(global_distance, brute.min(axis=1), atol=1e-5)
        np.testing.assert_array_equal(global_segment[unique], best[unique])


def test_track_follows_the_lemniscate_through_its_crossing():
    curve = np.asarray(classic_curves()["lemniscate"])
    start = 10
    positions = walk(curve, start, N + 2, 4, offset_m=0.02)
    segment, distance, passed = map(np.asarray, follow(jnp.asarray(curve), jnp.asarray(positions), start))
    steps = np.diff(np.concatenate([[start], segment])) % N
    assert set(steps) <= {0, 1}
    np.testing.assert_allclose(distance, 0.02, atol=2e-3)
    assert passed[-1] == N
    # The trap it avoids: near the crossing a global search jumps to the other branch.
    global_segment, _ = map(np.asarray, nearest(jnp.asarray(curve), jnp.asarray(positions)))
    assert np.any(np.abs(global_segment - segment) > N // 4)


@pytest.mark.parametrize("start", [0, 37, 99])
def test_path_percent_of_a_lap_and_of_half_a_lap(curves, start):
    curve = jnp.asarray(curves[7])
    positions = walk(curves[7], start, N, 4)
    segment, distance, passed = map(np.asarray, follow(curve, jnp.asarray(positions), start))
    assert np.all(distance < 1e-5)
    # Position 4 j is on point start + j: j points passed, %path proportional, 100 after a lap.
    np.testing.assert_array_equal(passed[::4], np.arange(N + 1))
    assert float(T.path_percent(jnp.asarray(passed[4 * N // 2]), N)) == 50.0
    assert float(T.path_percent(jnp.asarray(passed[-1]), N)) == 100.0


def test_points_passed_off_track_do_not_count(curves):
    curve = jnp.asarray(curves[8])
    positions = walk(curves[8], 20, 30, 4, offset_m=0.02)
    # From the middle of segment 30 to the middle of segment 39 at h_e = 0.15: points 31-39 passed off track.
    positions[42:79] = walk(curves[8], 30, 10, 4, offset_m=0.15)[2:39]
    _, distance, passed = map(np.asarray, follow(curve, jnp.asarray(positions), 20))
    assert np.all(distance[42:79] > T.TRACK_TOLERANCE_M) and np.all(np.delete(distance, np.s_[42:79]) < 0.03)
    assert passed[-1] == 30 - 9


def test_points_ahead_wrap_around(curves):
    ahead = jax.jit(jax.vmap(T.points_ahead, in_axes=(None, 0, None)), static_argnums=2)
    got = np.asarray(ahead(jnp.asarray(curves[0]), jnp.asarray([0, 95, 99]), 7))
    np.testing.assert_array_equal(got[0], curves[0][1:8])
    np.testing.assert_array_equal(got[1], curves[0][[96, 97, 98, 99, 0, 1, 2]])
    np.testing.assert_array_equal(got[2], curves[0][0:7])


def test_random_start_is_a_curve_point_heading_to_the_next(curves):
    keys = jax.random.split(jax.random.key(5), 2000)
    index, position, heading = map(np.asarray, jax.jit(jax.vmap(T.random_start, in_axes=(0, None)))(keys, curves[0]))
    assert set(index) == set(range(N))
    np.testing.assert_array_equal(position, curves[0][index])
    step = curves[0][(index + 1) % N] - curves[0][index]
    np.testing.assert_allclose(
        np.stack([np.cos(heading), np.sin(heading)], -1), step / np.linalg.norm(step, axis=-1, keepdims=True), atol=1e-6
    )


@pytest.mark.parametrize("which", ["random", "circle"])
def test_error_of_a_path_at_a_constant_offset(curves, which):
    curve = curves[9] if which == "random" else np.asarray(classic_curves()["circle"])
    length = float(T.curve_length(curve))
    # Three points in the middle of each segment, 5 cm off it, sides alternating by segment: each is
    # 5 cm from the curve (near a point of the curve the next segment could be nearer on the inside).
    edge = np.roll(curve, -1, axis=0) - curve
    fraction = np.tile([0.375, 0.5, 0.625], N)
    side = np.where(np.arange(N) % 2 == 0, 0.05, -0.05).repeat(3)
    normal = edge @ np.array([[0.0, 1.0], [-1.0, 0.0]]) / np.linalg.norm(edge, axis=-1, keepdims=True)
    positions = (
        curve.repeat(3, axis=0) + fraction[:, None] * edge.repeat(3, axis=0) + side[:, None] * normal.repeat(3, axis=0)
    )
    # Padding that the mask leaves out.
    positions = np.concatenate([positions, np.full((50, 2), 9.0)]).astype(np.float32)
    mask = np.arange(len(positions)) < 3 * N
    error = float(jax.jit(T.recorded_path_error)(jnp.asarray(curve), jnp.asarray(positions), jnp.asarray(mask)))
    np.testing.assert_allclose(error, 0.05 / length, rtol=1e-4)
    assert 0.003 < error < 0.005  # the paper's order of magnitude (Tables 1-2)
    running = T.path_error(jnp.asarray(0.05 * 3 * N), jnp.asarray(3 * N), jnp.asarray(length))
    np.testing.assert_allclose(float(running), 0.05 / length, rtol=1e-6)


def test_error_readings_of_a_hand_made_run_that_laps_then_drifts():
    """A run on the circle: 10 positions on the curve (the lap), then 5 at 5 cm (still on track), then
    5 at 0.6 m (lost), then padding. Each reading averages its own stretch of the record."""
    curve = np.asarray(classic_curves()["circle"])
    length = float(T.curve_length(curve))
    radius = float(np.linalg.norm(curve[0]))  # the circle is centred on the origin
    angles = np.linspace(0.0, 1.0, 20)
    offsets = np.concatenate([np.zeros(10), np.full(5, 0.05), np.full(5, 0.6)])
    positions = np.stack([np.cos(angles), np.sin(angles)], -1) * (radius + offsets)[:, None]
    # The nearest point of the polygon is a little inside the circle between its vertices.
    _, exact = jax.vmap(T.nearest_segment, in_axes=(None, 0))(jnp.asarray(curve), jnp.asarray(positions, jnp.float32))
    exact = np.asarray(exact)
    positions = np.concatenate([positions, np.full((4, 2), np.nan)]).astype(np.float32)
    valid = np.isfinite(positions).all(-1)
    readings = jax.jit(T.path_error_readings)(jnp.asarray(curve), jnp.asarray(np.nan_to_num(positions)),
                                              jnp.asarray(valid), jnp.asarray(10))
    np.testing.assert_allclose(float(readings["lap_or_lost"]), exact[:10].mean() / length, rtol=1e-5)
    # Algorithm 1's episode: on to the first position at or beyond 0.1 m, that one included.
    np.testing.assert_allclose(float(readings["until_lost"]), exact[:16].mean() / length, rtol=1e-5)
    np.testing.assert_allclose(float(readings["whole_run"]), exact.mean() / length, rtol=1e-5)
    assert float(readings["lap_or_lost"]) < 0.1 / length < float(readings["whole_run"])
    assert set(readings) == set(T.ERROR_READINGS)


def test_first_at_or_beyond_keeps_the_first_crossing_and_all_when_none():
    distance = jnp.asarray([0.0, 0.05, 0.2, 0.01, 0.3, 0.0])
    valid = jnp.asarray([True] * 5 + [False])
    np.testing.assert_array_equal(T.first_at_or_beyond(distance, valid, 0.1), [True, True, True, False, False, False])
    np.testing.assert_array_equal(T.first_at_or_beyond(distance * 0.1, valid, 0.1), [True] * 5 + [False])
