"""ExplorerBot's two baselines, random and hand-coded, as policies shaped like a learned one.

A policy here is `policy(params, obs) -> actions`, batched: obs (N, 6 h) float32 as
`envs_mjx.explorer` lays it out (the newest frame first: [0:2] motor speeds, [2:6] ToF readings
left to right), actions (N,) int32 indices, or (N, 2) float32 motor speeds in action space 0.

Random (the paper's "Random" column of Figs. 4 and 6): uniform over the action space's discrete
actions (space 0: each motor speed uniform in [-1, 1]). Its `params` is a PRNG key, which the
caller must replace every step, exactly where a learned policy's parameters go: in a roll-out,
`key_act, key = split(key)` and `policy(key_act, obs)`. A call site that holds its policy state
fixed over a roll-out (`jaxrl_robots.evaluate.make_evaluate`) would repeat the same draw; run the
random policy with a per-step key instead.

Hand-coded (section "Experiments": "a linear combination of the ToF distance readings to determine a
speed for each motor"), Braitenberg-style on proximities p_i = 1 - tof^(i) (0 nothing in range, 1
touching), p_1 leftmost:

    forward = cruise - brake_inner (p_2 + p_3) - brake_outer (p_1 + p_4)
    turn    = turn_outer (p_1 - p_4) + turn_inner (p_2 - p_3) + turn_bias (p_2 + p_3)
    m_left  = clip(forward + turn, -1, 1),   m_right = clip(forward - turn, -1, 1)

so it drives straight at `cruise` in open space, slows as obstacles come into range, and turns
away from the nearer side (turn > 0 is to the right). `turn_bias` turns right when the inner
pair sees an obstacle head-on, where the left-right terms cancel. A disc turning in place never
collides, so braking into a turn on the spot is always safe. The gains (`hand_coded_gains()`'s
defaults: cruise 0.9, brake_inner 1.3, brake_outer 0, turn_outer 1.7, turn_inner 0.3, turn_bias
2.3) were tuned in this simulator at 50 Hz (the paper's rate for it), in action space 0, by a
random and then a local search for the most ToF reward per step less 0.05 per collision per
minute, with a mean motor-speed sum of at least 1 asked for (else parking in front of a wall, all
readings near 0.9, scores about as well); docs/envs.md has the measurements. Its `params` is a
`HandCodedGains` pytree, so a sweep can vary the gains. In a discrete action space the speeds are mapped to the nearest
action (`nearest_action`), the teacher's labels for imitation pre-training.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from envs_mjx.core import Array, Key, pytree_dataclass
from envs_mjx.explorer import NUM_ACTIONS, PRESETS, ExplorerConfig, delta_table

# Weight of the turn against the forward component when a wanted pair of motor speeds is mapped
# to a preset. Space 3 can only turn by backing a wheel, so in plain motor-speed distance gentle
# curves map to its slow forward preset and the robot turns too late; weighing the turn 8 times
# makes it turn when the continuous policy curves. ToF reward per step at 10 Hz, 64 rooms x 2 min:
# space 3 -0.03 at weight 1, 0.25 at 2, 0.69 at 6, 0.72 at 10 (8: 0.74 over 3 min); space 2, whose
# presets turn while driving forward, 0.75 at weight 1 and 0.41 to 0.43 at 2 to 10.
TURN_WEIGHT = {2: 1.0, 3: 8.0}


@pytree_dataclass
class HandCodedGains:
    """Gains of the hand-coded policy, () float32 each, in motor-speed units per unit proximity."""

    cruise: Array  # forward speed in open space
    brake_inner: Array  # forward speed lost per unit proximity of each inner sensor
    brake_outer: Array  # forward speed lost per unit proximity of each outer sensor
    turn_outer: Array  # right turn per unit of (p_1 - p_4)
    turn_inner: Array  # right turn per unit of (p_2 - p_3)
    turn_bias: Array  # right turn per unit of (p_2 + p_3), breaking the head-on tie


def hand_coded_gains(cruise: float = 0.9, brake_inner: float = 1.3, brake_outer: float = 0.0,
                     turn_outer: float = 1.7, turn_inner: float = 0.3, turn_bias: float = 2.3) -> HandCodedGains:
    """The tuned gains (defaults), or others, as a `HandCodedGains` pytree."""
    values = dict(cruise=cruise, brake_inner=brake_inner, brake_outer=brake_outer, turn_outer=turn_outer,
                  turn_inner=turn_inner, turn_bias=turn_bias)
    return HandCodedGains(**{k: jnp.asarray(v, jnp.float32) for k, v in values.items()})


def hand_coded_speeds(gains: HandCodedGains, obs: Array) -> Array:
    """The hand-coded motor speeds: obs (N, 6 h) -> (N, 2) float32 (left, right) in [-1, 1]."""
    p = 1.0 - obs[:, 2:6]
    forward = gains.cruise - gains.brake_inner * (p[:, 1] + p[:, 2]) - gains.brake_outer * (p[:, 0] + p[:, 3])
    turn = gains.turn_outer * (p[:, 0] - p[:, 3]) + gains.turn_inner * (p[:, 1] - p[:, 2]) + gains.turn_bias * (
        p[:, 1] + p[:, 2])
    return jnp.clip(jnp.stack([forward + turn, forward - turn], axis=-1), -1.0, 1.0)


def nearest_action(config: ExplorerConfig, speeds: Array, motors: Array) -> Array:
    """The action of config.action_space that comes closest to motor speeds `speeds`. Batched.

    speeds, motors: (N, 2), the wanted and the current motor speeds. Returns (N,) int32; in space
    0 the speeds themselves, (N, 2). Spaces 2 and 3: the preset nearest in the distance
    (d forward)^2 + w^2 (d turn)^2 between (forward, turn) = (m_left + m_right, m_left - m_right),
    w = `TURN_WEIGHT[space]` (ties to the lower index). Space 1: per motor, the change
    (-delta, 0, +delta) whose clipped result is nearest the wanted speed (the distance separates by
    motor, so this is the nearest of the nine).
    """
    if config.action_space == 0:  # static config
        return speeds
    if config.action_space == 1:
        steps = jnp.asarray(delta_table(config.speed_delta)[[0, 3, 6], 0])  # (-d, 0, +d)
        reached = jnp.clip(motors[:, :, None] + steps, -1.0, 1.0)  # (N, 2, 3)
        choice = jnp.argmin(jnp.abs(reached - speeds[:, :, None]), axis=-1)
        return (3 * choice[:, 0] + choice[:, 1]).astype(jnp.int32)
    weight = TURN_WEIGHT[config.action_space]

    def motion(m: Array) -> Array:
        return jnp.stack([m[..., 0] + m[..., 1], weight * (m[..., 0] - m[..., 1])], axis=-1)

    presets = jnp.asarray(PRESETS[config.action_space], jnp.float32)
    distance = jnp.sum((motion(speeds)[:, None, :] - motion(presets)[None]) ** 2, axis=-1)
    return jnp.argmin(distance, axis=-1).astype(jnp.int32)


def make_hand_coded_policy(config: ExplorerConfig) -> Callable[[HandCodedGains, Array], Array]:
    """`policy(gains, obs (N, 6 h)) -> actions` of the hand-coded controller in config's action space."""

    def policy(gains: HandCodedGains, obs: Array) -> Array:
        return nearest_action(config, hand_coded_speeds(gains, obs), obs[:, 0:2])

    return policy


def make_random_policy(config: ExplorerConfig) -> Callable[[Key, Array], Array]:
    """`policy(key, obs (N, 6 h)) -> actions`, uniform over config's action space; a new key each step."""

    def policy(key: Key, obs: Array) -> Array:
        num_envs = obs.shape[0]
        if config.action_space == 0:  # static config
            return jax.random.uniform(key, (num_envs, 2), jnp.float32, -1.0, 1.0)
        return jax.random.randint(key, (num_envs,), 0, NUM_ACTIONS[config.action_space], jnp.int32)

    return policy
