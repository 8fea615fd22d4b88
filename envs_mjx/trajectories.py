"""Closed planar curves for the spherical robot of seeds/002 (Nor 2024), and the paper's path metrics.

A curve is a closed polygon, (n, 2) float32 (x, y) in metres, n = 100 in the paper: point n - 1
joins back to point 0, which is not repeated. Segment i runs from point i to point i + 1 (mod n).
Points are spaced evenly in arc length, so "a point passed" (Fig. 7, eq. 5.2) is the same
distance, l_d / n, on every curve. All functions are per-example (the caller vmaps) and pure.

Random curves (section 4, eqs. 4.6-4.8). The print gives x_i = r_i sin t_i, y_i = r_i cos t_i,
t_i in [0, 2 pi) (4.6); a log-spaced vector v_log = {10^x, -2.1 <= x <= 1.61} (4.7); and
r = r1 + r0 . sin(theta0 t + omega0) with r0, theta0, omega0 ~ N(0, 1), r0 weighted by v_log
componentwise, and r1 all ones (4.8). Taken literally this is not a usable curve: with one
independent sinusoid per point the radius is noise; with real frequencies theta0 ~ N(0, 1) the
radius does not return to its start at t = 2 pi, so the curve does not close; and weights up to
10^1.61 = 41 make r negative. Our reading keeps the parts that can be kept:

    r(t) = 1 + A w(t) / max_t |w(t)|,   w(t) = sum_{k=2}^{K+1} a_k v_k sin(k t + phi_k),
    a_k, phi_k ~ N(0, 1),   v_k = 10^{x_k} / 10^{x_1},  x_k spaced evenly from 1.61 down to -2.1,
    A ~ U(0.22, 0.42),   (x, y) = 2 m * r(t) (sin t, cos t),

with K = 10 (`RandomCurveConfig`). So: the "." of (4.8) is a sum over harmonics (a smooth random
radius profile), the frequencies are the integers 2 .. K + 1 (the curve closes and is smooth;
k = 1 only moves a near-circle off the origin), the largest v_log weight goes with the lowest
harmonic (amplitudes fall by 10^-3.71 from the first harmonic to the last, 0.39 a harmonic), r1 = 1
is a circle of 2 m (the radius of the paper's circle, Table 2), and the size of the perturbation,
which the print leaves open, is set by its peak A: r >= 1 - A > 0, so the radius is positive and
the curve is star-shaped about the origin, and the range of A makes the lengths l_d cover Table
1's 12.9-14.3 m (mean 13.6). The curve is sampled at 1000 values of t, resampled to n points at
equal arc length, and accepted if its length is in [12.5, 14.6] m, its radius at least 0.5 m,
its curvature at most 2.5 1/m (radius of curvature >= 0.4 m) and it does not cross itself; else
it is drawn again inside the jitted program (`lax.while_loop`). About 85 % of draws are
accepted (docs/spherical.md gives the measurements).

Random rectangles (`random_rectangle`, ours): training curves with 90 deg corners, which the
random curves lack; `envs_mjx.spherical`'s `polygon_share` mixes them into the training bank.

Classic curves (Table 2): rectangle 2.1 x 1.4 m (perimeter 7.0 m; sides multiples of the
0.07 m spacing so that its corners are points), circle of radius 2 m (100-gon perimeter 12.564 m)
and Bernoulli's lemniscate scaled to a 100-gon length of 13.627 m.

Tracking and metrics: `track` follows the robot's segment locally (a window of segments ahead),
which never jumps to another part of a curve that comes near itself (the lemniscate's crossing);
Error (eq. 5.1) is the mean distance to the curve over the recorded positions divided by l_d;
%path (eq. 5.2) counts the points passed under Fig. 7's rule.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp

from envs_mjx.core import Array, Key

NUM_POINTS = 100  # points of every curve in the paper (section 4)
TRACK_TOLERANCE_M = 0.1  # h_e below which a point counts as passed (Fig. 7); the episode ends beyond it
RECTANGLE_SIDES_M = (2.1, 1.4)  # Table 2's rectangle: perimeter 7.0 m, 30 and 20 spacings of 0.07 m
RANDOM_RECTANGLE_SPACING_M = (0.05, 0.14)  # `random_rectangle`'s point spacing: perimeters 5-14 m
RANDOM_RECTANGLE_MIN_SIDE_POINTS = 10  # its shortest side, in spacings: aspect ratios up to 4
CIRCLE_RADIUS_M = 2.0  # Table 2's circle: its 100-gon has perimeter 12.564 m
LEMNISCATE_LENGTH_M = 13.627  # Table 2's Bernoulli lemniscate, length of the polygon
_TINY = 1e-12


@dataclasses.dataclass(frozen=True)
class RandomCurveConfig:
    """Settings of `random_curve`, our reading of eqs. (4.6)-(4.8) (module docstring)."""

    scale_m: float = 2.0  # radius of the unperturbed curve r = 1 (eq. 4.8's r1), m
    num_harmonics: int = 10  # K: the radius has harmonics k = 2 .. K + 1 of t
    log_weight_range: tuple[float, float] = (1.61, -2.1)  # eq. (4.7): weights 10^x, x evenly spaced, lowest k first
    peak_range: tuple[float, float] = (0.22, 0.42)  # max |r - 1|, drawn uniformly per curve (sets the length)
    dense_points: int = 1000  # samples of t before resampling to equal arc length
    length_bounds_m: tuple[float, float] = (12.5, 14.6)  # accepted polygon lengths, m
    min_radius_m: float = 0.5  # accepted distance of every point from the origin, m
    max_curvature_per_m: float = 2.5  # accepted |curvature| at every point, 1/m (radius >= 0.4 m)
    max_draws: int = 64  # draws before giving up and returning the circle r = 1 (never seen)


def edges(curve: Array) -> Array:
    """Segment vectors point i -> point i + 1 (mod n): (n, 2) float32, m. Per-example."""
    return jnp.roll(curve, -1, axis=0) - curve


def curve_length(curve: Array) -> Array:
    """Length of the closed polygon, () float32, m; the paper's l_d for a desired curve. Per-example."""
    return jnp.sum(jnp.linalg.norm(edges(curve), axis=-1))


def curvature(curve: Array) -> Array:
    """Discrete curvature at each point, (n,) float32, 1/m, > 0 turning left. Per-example.

    The turning angle between the segments into and out of point i over their mean length.
    """
    e_in = jnp.roll(edges(curve), 1, axis=0)
    e_out = edges(curve)
    turn = jnp.arctan2(_cross(e_in, e_out), jnp.sum(e_in * e_out, axis=-1))
    mean_length = 0.5 * (jnp.linalg.norm(e_in, axis=-1) + jnp.linalg.norm(e_out, axis=-1))
    return turn / jnp.maximum(mean_length, _TINY)


def self_intersects(curve: Array) -> Array:
    """Whether two non-adjacent segments of the polygon cross, () bool. Per-example, O(n^2).

    Proper crossings only (each segment's ends strictly on opposite sides of the other's line);
    touching and collinear overlap are not flagged, which random curves never do.
    """
    a = curve
    b = jnp.roll(curve, -1, axis=0)
    n = curve.shape[0]

    def side(p, q, r):  # (n, n): orientation of r[j] against segment p[i] -> q[i]
        return _cross((q - p)[:, None, :], r[None, :, :] - p[:, None, :])

    straddles = side(a, b, a) * side(a, b, b) < 0  # [i, j]: segment j's ends straddle segment i's line
    crosses = straddles & straddles.T
    gap = jnp.abs(jnp.arange(n)[:, None] - jnp.arange(n)[None, :])
    adjacent = (gap <= 1) | (gap == n - 1)
    return jnp.any(crosses & ~adjacent)


def resample(points: Array, num_points: int) -> Array:
    """A closed polyline resampled to `num_points` points at equal arc length. Per-example.

    points: (M, 2) float32, m, closed (point M - 1 joins point 0). Returns (num_points, 2): point 0
    is points[0], then every l / num_points along the polyline, l its length.
    """
    closed = jnp.concatenate([points, points[:1]], axis=0)
    arc = jnp.concatenate([jnp.zeros((1,), points.dtype), jnp.cumsum(jnp.linalg.norm(edges(points), axis=-1))])
    targets = jnp.arange(num_points, dtype=points.dtype) * (arc[-1] / num_points)
    return jnp.stack([jnp.interp(targets, arc, closed[:, 0]), jnp.interp(targets, arc, closed[:, 1])], axis=-1)


def random_radius(key: Key, t: Array, config: RandomCurveConfig = RandomCurveConfig()) -> Array:
    """A random radius profile r(t), our reading of eqs. (4.7)-(4.8); (M,) float32, units of scale_m.

    t: (M,) float32, rad. r = 1 + A w / max |w|, w a sum of harmonics k = 2 .. K + 1 with N(0, 1)
    amplitudes weighted by v_log (eq. 4.7) and N(0, 1) phases (eq. 4.8's omega0), A uniform in
    `peak_range`; the max is over the samples t. Per-example.
    """
    key_amplitude, key_phase, key_peak = jax.random.split(key, 3)
    k = jnp.arange(2, config.num_harmonics + 2, dtype=jnp.float32)
    high, low = config.log_weight_range
    weights = 10.0 ** (jnp.linspace(high, low, config.num_harmonics, dtype=jnp.float32) - high)
    amplitude = jax.random.normal(key_amplitude, (config.num_harmonics,)) * weights
    phase = jax.random.normal(key_phase, (config.num_harmonics,))
    wave = amplitude @ jnp.sin(k[:, None] * t[None, :] + phase[:, None])
    peak = jax.random.uniform(key_peak, (), minval=config.peak_range[0], maxval=config.peak_range[1])
    return 1.0 + peak * wave / jnp.maximum(jnp.max(jnp.abs(wave)), _TINY)


def polar_curve(radius: Array, t: Array) -> Array:
    """Eq. (4.6): points (r sin t, r cos t), (M, 2); clockwise for increasing t. Per-example."""
    return jnp.stack([radius * jnp.sin(t), radius * jnp.cos(t)], axis=-1)


def draw_curve(key: Key, num_points: int = NUM_POINTS, config: RandomCurveConfig = RandomCurveConfig()) -> Array:
    """One candidate random curve, before the acceptance test: (num_points, 2) float32, m. Per-example."""
    t = jnp.arange(config.dense_points, dtype=jnp.float32) * (2 * math.pi / config.dense_points)
    dense = config.scale_m * polar_curve(random_radius(key, t, config), t)
    return resample(dense, num_points)


def curve_accepted(curve: Array, config: RandomCurveConfig = RandomCurveConfig()) -> Array:
    """Whether a candidate passes `random_curve`'s tests, () bool. Per-example.

    Length in `length_bounds_m`, every point at least `min_radius_m` from the origin, |curvature|
    at most `max_curvature_per_m` everywhere, and no self-intersection.
    """
    length = curve_length(curve)
    low, high = config.length_bounds_m
    return (
        (length >= low)
        & (length <= high)
        & (jnp.min(jnp.linalg.norm(curve, axis=-1)) >= config.min_radius_m)
        & (jnp.max(jnp.abs(curvature(curve))) <= config.max_curvature_per_m)
        & ~self_intersects(curve)
    )


def random_curve(key: Key, num_points: int = NUM_POINTS, config: RandomCurveConfig = RandomCurveConfig()) -> Array:
    """A random closed curve (eqs. 4.6-4.8, our reading), (num_points, 2) float32, m. Per-example.

    Candidates from `draw_curve` are drawn from fresh keys until one passes `curve_accepted`
    (about 85 % do); after `max_draws` failures, which the defaults make impossible in practice
    (0.15^64 = 2e-53), the circle r = 1 is returned. Clockwise, points evenly spaced in arc length.
    """

    def draw(i):
        curve = draw_curve(jax.random.fold_in(key, i), num_points, config)
        return i + 1, curve, curve_accepted(curve, config)

    def rejected(carry):
        i, _, accepted = carry
        return ~accepted & (i < config.max_draws)

    _, curve, accepted = jax.lax.while_loop(rejected, lambda carry: draw(carry[0]), draw(0))
    t = jnp.arange(num_points, dtype=jnp.float32) * (2 * math.pi / num_points)
    circle = config.scale_m * polar_curve(jnp.ones_like(t), t)
    return jnp.where(accepted, curve, circle)


def rectangle(num_points: int = NUM_POINTS, sides_m: tuple[float, float] = RECTANGLE_SIDES_M) -> Array:
    """Table 2's rectangle centred on the origin, clockwise from its top left corner; (num_points, 2).

    Its corners are points only where each side is a whole number of spacings (the default is).
    """
    half_x, half_y = 0.5 * sides_m[0], 0.5 * sides_m[1]
    corners = jnp.asarray([[-half_x, half_y], [half_x, half_y], [half_x, -half_y], [-half_x, -half_y]], jnp.float32)
    return resample(corners, num_points)


def random_rectangle(key: Key, num_points: int = NUM_POINTS,
                     spacing_range_m: tuple[float, float] = RANDOM_RECTANGLE_SPACING_M,
                     min_side_points: int = RANDOM_RECTANGLE_MIN_SIDE_POINTS) -> Array:
    """A random rectangle for training, (num_points, 2) float32, m. Per-example.

    Ours, not the paper's: its random curves (eqs. 4.6-4.8) are smooth, so a policy trained on them
    alone never meets a 90 deg corner before Table 2's rectangle. Like that rectangle, the corners
    are points: the long and short sides are n and num_points / 2 - n spacings, n drawn uniformly
    from [min_side_points, num_points / 2 - min_side_points], the spacing uniformly from
    `spacing_range_m` (perimeter num_points x spacing: 5-14 m at the defaults, Table 2's rectangle
    7.0 m, the random curves 12.5-14.6 m). Centred on the origin, turned by a uniform angle,
    clockwise from a corner.
    """
    key_side, key_spacing, key_angle = jax.random.split(key, 3)
    half = num_points // 2
    n = jax.random.randint(key_side, (), min_side_points, half - min_side_points + 1)
    spacing = jax.random.uniform(key_spacing, (), jnp.float32, *spacing_range_m)
    half_x = 0.5 * spacing * n.astype(jnp.float32)
    half_y = 0.5 * spacing * (half - n).astype(jnp.float32)
    corners = jnp.stack([jnp.stack([-half_x, half_y]), jnp.stack([half_x, half_y]),
                         jnp.stack([half_x, -half_y]), jnp.stack([-half_x, -half_y])])
    angle = jax.random.uniform(key_angle, (), jnp.float32, 0.0, 2 * math.pi)
    c, s = jnp.cos(angle), jnp.sin(angle)
    rotation = jnp.stack([jnp.stack([c, -s]), jnp.stack([s, c])])
    return resample(corners @ rotation.T, num_points)


def circle(num_points: int = NUM_POINTS, radius_m: float = CIRCLE_RADIUS_M) -> Array:
    """Table 2's circle, eq. (4.6) with r = radius_m: clockwise from the top; (num_points, 2)."""
    t = jnp.arange(num_points, dtype=jnp.float32) * (2 * math.pi / num_points)
    return polar_curve(jnp.full_like(t, radius_m), t)


def lemniscate(num_points: int = NUM_POINTS, length_m: float = LEMNISCATE_LENGTH_M, dense_points: int = 4096) -> Array:
    """Bernoulli's lemniscate (x^2 + y^2)^2 = a^2 (x^2 - y^2), its polygon scaled to length_m; (num_points, 2).

    Starts at the right tip (a, 0), around the right lobe first; it crosses itself at the origin,
    which is points num_points / 4 and 3 num_points / 4 when num_points is a multiple of 4.
    """
    t = jnp.arange(dense_points, dtype=jnp.float32) * (2 * math.pi / dense_points)
    scale = 1.0 / (1.0 + jnp.sin(t) ** 2)
    curve = resample(jnp.stack([jnp.cos(t) * scale, jnp.sin(t) * jnp.cos(t) * scale], axis=-1), num_points)
    return curve * (length_m / curve_length(curve))


@functools.partial(jax.jit, static_argnums=0)
def classic_curves(num_points: int = NUM_POINTS) -> dict[str, Array]:
    """Table 2's curves by name: "rectangle", "circle", "lemniscate", each (num_points, 2) float32, m.
    One compiled program per num_points: called outside a trace, its small ops would otherwise
    each compile on their own."""
    return {"rectangle": rectangle(num_points), "circle": circle(num_points), "lemniscate": lemniscate(num_points)}


def _cross(u: Array, v: Array) -> Array:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _project(start: Array, end: Array, position: Array) -> tuple[Array, Array]:
    """Distance from position to segments start -> end, and the fraction along each; (...) each."""
    direction = end - start
    along = jnp.sum((position - start) * direction, axis=-1) / jnp.maximum(jnp.sum(direction**2, axis=-1), _TINY)
    along = jnp.clip(along, 0.0, 1.0)
    # Interpolated as a lerp, so along = 1 gives `end` exactly: the two segments at a point then tie
    # exactly, and `track` can break the tie towards the later one.
    foot = (1.0 - along)[..., None] * start + along[..., None] * end
    return jnp.linalg.norm(position - foot, axis=-1), along


def segment_projection(curve: Array, position: Array, segment: Array) -> tuple[Array, Array]:
    """Distance from a point to segment `segment` -> `segment` + 1 (mod n), and the fraction along it.

    curve: (n, 2); position: (2,) m; segment: () int32. Returns (distance () m, along () in [0, 1]),
    along the foot of the perpendicular (clamped to the segment) as a fraction of its length.
    Per-example.
    """
    n = curve.shape[0]
    return _project(curve[segment % n], curve[(segment + 1) % n], position)


def nearest_segment(curve: Array, position: Array) -> tuple[Array, Array]:
    """The segment nearest to a point over the whole curve, for the start of a run. Per-example.

    curve: (n, 2); position: (2,) m. Returns (segment () int32, distance () m); on a tie the lowest
    index.
    """
    distance, _ = _project(curve, jnp.roll(curve, -1, axis=0), position)
    segment = jnp.argmin(distance).astype(jnp.int32)
    return segment, distance[segment]


def track(curve: Array, position: Array, segment: Array, window: int) -> tuple[Array, Array]:
    """Follow the robot's segment forward: the nearest of segments segment .. segment + window (mod n).

    curve: (n, 2); position: (2,) m; segment: () int32, the robot's segment at the last step; window:
    static int < n. Returns (new_segment () int32 in [0, n), distance () m) to it, the paper's h_e
    (Fig. 5). The search is local and forward, so progress never jumps to another part of a curve
    that comes near itself; on a tie (a point exactly at the end of a segment is on two) the later
    segment wins, so a point the robot is on counts as reached (Fig. 7). A robot that moves more
    than `window` segments in one step is caught up over the following steps. Per-example.
    """
    n = curve.shape[0]
    candidates = (segment + jnp.arange(window + 1, dtype=jnp.int32)) % n
    distance, _ = _project(curve[candidates], curve[(candidates + 1) % n], position)
    best = window - jnp.argmin(distance[::-1])  # the last of equal minima
    return candidates[best], distance[best]


def points_ahead(curve: Array, segment: Array, n: int) -> Array:
    """The n curve points after the current segment's start: indices segment + 1 .. segment + n (mod
    num_points), (n, 2) float32, m; the paper's n nearest points ahead (eq. 4.1, Fig. 5; n = 7).
    Per-example: the env turns them into the robot frame.
    """
    num_points = curve.shape[0]
    return curve[(segment + 1 + jnp.arange(n, dtype=jnp.int32)) % num_points]


def random_start(key: Key, curve: Array) -> tuple[Array, Array, Array]:
    """A start on the curve (Algorithm 1, line 5): a uniformly random point and the direction onward.

    Returns (index () int32, position (2,) m, heading () rad): heading is the direction from point
    index to point index + 1, counterclockwise from +x, in (-pi, pi]. Start `track` at segment
    index. Per-example.
    """
    n = curve.shape[0]
    index = jax.random.randint(key, (), 0, n, dtype=jnp.int32)
    step = curve[(index + 1) % n] - curve[index]
    return index, curve[index], jnp.arctan2(step[1], step[0])


def segments_advanced(
    segment: Array, new_segment: Array, distance: Array, num_points: int, tolerance_m: float = TRACK_TOLERANCE_M
) -> Array:
    """Curve points passed in one `track` update under Fig. 7's rule, () int32. Per-example.

    The forward move new_segment - segment (mod num_points; a lap wraps), counted only while the
    robot is on the track, distance = h_e < tolerance_m. Summed over an episode it is the
    `advanced` of `passed_points`.
    """
    moved = jnp.mod(new_segment - segment, num_points)
    return jnp.where(distance < tolerance_m, moved, 0).astype(jnp.int32)


def passed_points(advanced: Array, num_points: int) -> Array:
    """Number of passed points (Fig. 7) after `advanced` segments on track from the start, () int32.

    The robot's projection H passes point start + j when it moves onto segment start + j, so each
    segment advanced is one point passed; the start point itself counts when the lap closes on it.
    Capped at num_points: a lap is every point once. Per-example.
    """
    return jnp.clip(advanced, 0, num_points).astype(jnp.int32)


def path_percent(passed: Array, num_points: int) -> Array:
    """Eq. (5.2): %path = passed points / points of the desired curve * 100, () float32. Per-example."""
    return passed.astype(jnp.float32) * (100.0 / num_points)


def path_error(distance_sum: Array, num_positions: Array, desired_length_m: Array) -> Array:
    """Eq. (5.1) from running sums: Error = sum_j h_e(j) / (m l_d), () float32. Per-example.

    distance_sum: () m, the sum of the distances h_e of the m recorded robot positions to the
    desired curve; num_positions: () m; desired_length_m: () l_d, m. Our reading of the print's garbled numerator:
    the mean deviation in units of the curve's length (5 cm on 13.6 m gives 0.0037; Table 1 has
    0.0046-0.0055).
    """
    return distance_sum / (jnp.maximum(num_positions, 1) * desired_length_m)


def recorded_path_error(curve: Array, positions: Array, mask: Array | None = None) -> Array:
    """Eq. (5.1) for a recorded path: mean distance of positions to the curve / its length, () float32.

    curve: (n, 2) the desired curve; positions: (m, 2) m, the robot's path; mask: (m,) bool, the
    positions recorded (all if None). Distances are to the nearest segment of the whole curve.
    Per-example.
    """
    _, distance = jax.vmap(nearest_segment, in_axes=(None, 0))(curve, positions)
    mask = jnp.ones(positions.shape[:1], bool) if mask is None else mask
    return path_error(jnp.sum(jnp.where(mask, distance, 0.0)), jnp.sum(mask), curve_length(curve))


# Eq. (5.1) under the other readings its text allows. The print gives Error = (garbled sum over j of
# h_e(j)) / (m l_d) and Algorithm 1's episode runs "while h_e < 0.1 [m] and ... t < tmax" (line 15),
# with no end at a completed lap; the env's `error` (`path_error`) ends the record at a lap or at
# h_e >= 0.1 m, so its Error on a completed lap is below 0.1 m / l_d (0.007 on a 13.6 m curve), which
# Table 3's maxima on completed laps (0.03-0.96) exceed. Which positions j the sum runs over is what
# the readings differ in; each is the mean distance of those positions to the curve over l_d.
ERROR_READINGS = ("lap_or_lost", "until_lost", "whole_run")


def first_at_or_beyond(distance: Array, valid: Array, bound_m: float) -> Array:
    """(m,) bool: the positions up to and including the first valid one with distance >= bound_m
    (all valid ones if none is), the record of a run that stops there. distance, valid: (m,)."""
    beyond = valid & (distance >= bound_m)
    before = jnp.cumsum(beyond.astype(jnp.int32)) - beyond.astype(jnp.int32) == 0  # no earlier one beyond
    return valid & before


def path_error_readings(curve: Array, positions: Array, valid: Array, lap_end: Array,
                        lose_distance_m: float = TRACK_TOLERANCE_M) -> dict:
    """Eq. (5.1) of one run that was not stopped (the robot driven for all of t_max), under each reading
    of `ERROR_READINGS`: {name: () float32}. Per-example.

    curve: (n, 2) the desired curve; positions: (m, 2) m, the robot after each action of the whole
    run; valid: (m,) bool, the positions recorded (the run's steps; False for padding); lap_end: ()
    int32, the number of steps to the end of the lap or the loss of the curve (the env's episode
    length, what `path_error` averages over).

      * "lap_or_lost": the first lap_end positions: the env's `error` (ours; distances here to the
        nearest segment of the whole curve, where the env's `track` searches a window ahead);
      * "until_lost": Algorithm 1's episode: every position until the first at h_e >= 0.1 m
        (`lose_distance_m`) or t_max, past a completed lap (a second lap counts);
      * "whole_run": every position of the t_max run, not stopping at 0.1 m: after the curve is lost
        (or after the lap) the robot's drift counts, without bound.
    """
    _, distance = jax.vmap(nearest_segment, in_axes=(None, 0))(curve, positions)
    distance = jnp.where(valid, distance, 0.0)
    length = curve_length(curve)
    step = jnp.arange(positions.shape[0])
    masks = {"lap_or_lost": valid & (step < lap_end),
             "until_lost": first_at_or_beyond(distance, valid, lose_distance_m),
             "whole_run": valid}
    return {name: path_error(jnp.sum(jnp.where(mask, distance, 0.0)), jnp.sum(mask), length)
            for name, mask in masks.items()}
