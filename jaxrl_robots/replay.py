"""Fixed-capacity ring-buffer replay as pytrees: uniform, two-bucket (win/lose) and proportional
prioritised sampling, and the n-step window. `make_replay(cfg)` binds one kind into a `Replay`
record of pure functions, which is all the training loop sees of it.

A `Buffer` holds any pytree of transitions; every leaf has a leading axis of `capacity`. Inserts
take a batch of N transitions at once (one per env) and wrap around, overwriting the oldest.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from envs_mjx.core import pytree_dataclass, static_field
from jaxrl_robots import sumtree
from jaxrl_robots.config import Config


@pytree_dataclass
class Transition:
    """One step of experience; leaves carry a leading batch axis where batched.

    obs_tm1: obs_shape float32; action: () int32 or (d,) float32; reward_t: () float32;
    obs_t: obs_shape float32 (the pre-reset observation, `State.final_obs`);
    discount_t: () float32, 0 where the episode terminated (no bootstrap), else 1.
    """

    obs_tm1: jax.Array
    action: jax.Array
    reward_t: jax.Array
    obs_t: jax.Array
    discount_t: jax.Array


@pytree_dataclass
class Buffer:
    data: Any  # pytree, leaves (capacity, ...)
    position: jax.Array  # () int32, next slot to write
    size: jax.Array  # () int32, filled slots, <= capacity
    capacity: int = static_field()


def init_buffer(example: Any, capacity: int) -> Buffer:
    """An empty buffer for transitions shaped like `example` (one transition, no batch axis)."""
    data = jax.tree.map(lambda x: jnp.zeros((capacity,) + jnp.shape(x), jnp.asarray(x).dtype), example)
    zero = jnp.zeros((), jnp.int32)
    return Buffer(data=data, position=zero, size=zero, capacity=capacity)


def insert_slots(buffer: Buffer, n: int, mask: jax.Array | None = None) -> tuple[jax.Array, jax.Array]:
    """Where `add_batch` writes each of n rows: (n,) int32 slots (`capacity` for a dropped row)
    and the () int32 number of rows kept."""
    keep = jnp.ones((n,), bool) if mask is None else mask
    rank = jnp.cumsum(keep.astype(jnp.int32)) - 1
    num_new = jnp.sum(keep.astype(jnp.int32))
    slot = jnp.where(keep, (buffer.position + rank) % buffer.capacity, buffer.capacity)
    if n > buffer.capacity:
        # With more kept rows than slots, only the last `capacity` may land (no double writes).
        slot = jnp.where(rank >= num_new - buffer.capacity, slot, buffer.capacity)
    return slot, num_new


def add_batch(buffer: Buffer, batch: Any, mask: jax.Array | None = None) -> Buffer:
    """Insert the transitions of `batch` (leaves (N, ...)) where `mask` (N,) bool is set (all if None).

    Kept transitions go to consecutive slots from `position` in batch order, wrapping at capacity;
    masked-out ones are dropped by scattering them out of bounds.
    """
    slot, num_new = insert_slots(buffer, jax.tree.leaves(batch)[0].shape[0], mask)
    data = jax.tree.map(lambda d, x: d.at[slot].set(x, mode="drop"), buffer.data, batch)
    return Buffer(
        data=data,
        position=(buffer.position + num_new) % buffer.capacity,
        size=jnp.minimum(buffer.size + num_new, buffer.capacity),
        capacity=buffer.capacity,
    )


def sample_indices(buffer: Buffer, key: jax.Array, batch_size: int) -> jax.Array:
    """(batch_size,) int32 slots drawn uniformly from the filled ones (slot 0 if empty)."""
    return jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1), jnp.int32)


def gather(buffer: Buffer, indices: jax.Array) -> Any:
    return jax.tree.map(lambda d: d[indices], buffer.data)


def sample_uniform(buffer: Buffer, key: jax.Array, batch_size: int) -> Any:
    """A batch of `batch_size` transitions drawn uniformly with replacement from the filled slots."""
    return gather(buffer, sample_indices(buffer, key, batch_size))


@pytree_dataclass
class TwoBucket:
    """The paper's two-bucket replay (seeds/000, section II, "Priority Experience Replay").

    Transitions with reward +1 go to `win`, the rest to `lose`; a batch draws half from each,
    and all from `lose` while `win` is empty.
    """

    win: Buffer
    lose: Buffer


def init_two_bucket(example: Any, capacity: int, win_capacity: int) -> TwoBucket:
    return TwoBucket(win=init_buffer(example, win_capacity), lose=init_buffer(example, capacity))


def add_two_bucket(buckets: TwoBucket, batch: Transition, mask: jax.Array | None = None) -> TwoBucket:
    """Rows with a positive reward (the paper's reward +1; with n-step returns, a success inside
    the window) go to `win`, the others to `lose`; rows where `mask` (N,) is False are dropped."""
    keep = jnp.ones(batch.reward_t.shape, bool) if mask is None else mask
    is_win = batch.reward_t > 0.0
    return TwoBucket(
        win=add_batch(buckets.win, batch, keep & is_win), lose=add_batch(buckets.lose, batch, keep & ~is_win)
    )


def sample_two_bucket(buckets: TwoBucket, key: jax.Array, batch_size: int) -> Any:
    """`batch_size` // 2 from each bucket (the rest from `lose`); all from `lose` while `win` is
    empty, and all from `win` while `lose` is (a task whose every reward is positive)."""
    key_first, key_second, key_lose, key_win = jax.random.split(key, 4)
    half = batch_size // 2

    def draw(k_primary, k_other, primary: Buffer, other: Buffer, size: int):
        a, b = sample_uniform(primary, k_primary, size), sample_uniform(other, k_other, size)
        return jax.tree.map(lambda x, y: jnp.where(primary.size > 0, x, y), a, b)

    first = draw(key_first, key_win, buckets.lose, buckets.win, batch_size - half)
    second = draw(key_second, key_lose, buckets.win, buckets.lose, half)
    return jax.tree.map(lambda a, b: jnp.concatenate([a, b]), first, second)


@pytree_dataclass
class Prioritized:
    """Proportional prioritised replay (Schaul et al. 2016, section 3.3 and Algorithm 1).

    Slot i is drawn with probability P(i) = p_i^alpha / sum_k p_k^alpha, where the priority p_i
    is |TD error| + eps of its last update; the sum tree holds p_i^alpha. New transitions enter
    at the largest priority seen so far, so each is replayed at least about once.
    """

    buffer: Buffer
    tree: sumtree.SumTree
    max_priority: jax.Array  # () float32, largest p_i so far (1 at the start)


def init_prioritized(example: Any, capacity: int) -> Prioritized:
    return Prioritized(
        buffer=init_buffer(example, capacity), tree=sumtree.init(capacity), max_priority=jnp.ones((), jnp.float32)
    )


def add_prioritized(per: Prioritized, batch: Any, alpha: float, mask: jax.Array | None = None) -> Prioritized:
    """Insert like `add_batch`; each kept row gets the priority max_priority^alpha."""
    n = jax.tree.leaves(batch)[0].shape[0]
    slot, _ = insert_slots(per.buffer, n, mask)
    priority = jnp.full((n,), per.max_priority**alpha, jnp.float32)
    tree = sumtree.update(per.tree, jnp.minimum(slot, per.buffer.capacity - 1), priority, slot < per.buffer.capacity)
    return Prioritized(buffer=add_batch(per.buffer, batch, mask), tree=tree, max_priority=per.max_priority)


def importance_weights(per: Prioritized, indices: jax.Array, beta: jax.Array) -> jax.Array:
    """(B,) float32 weights (N P(i))^-beta, divided by their largest value in the batch.

    Computed in log space, so tiny priorities in float32 give small weights for the others
    instead of inf / inf. (Schaul et al. divide by the largest weight of the whole buffer; the
    batch maximum is the common practical choice and keeps the weights in (0, 1].)
    """
    prob = sumtree.leaves(per.tree)[indices] / sumtree.total(per.tree)
    tiny = jnp.finfo(jnp.float32).tiny
    log_w = -beta * (jnp.log(jnp.maximum(per.buffer.size, 1).astype(jnp.float32)) + jnp.log(jnp.maximum(prob, tiny)))
    return jnp.exp(log_w - jnp.max(log_w))


def sample_prioritized(
    per: Prioritized, key: jax.Array, batch_size: int, beta: jax.Array
) -> tuple[Any, jax.Array, jax.Array]:
    """A stratified prioritised batch: (transitions, (B,) int32 slots, (B,) importance weights)."""
    indices = sumtree.sample_stratified(per.tree, key, batch_size)
    return gather(per.buffer, indices), indices, importance_weights(per, indices, beta)


def update_priorities(
    per: Prioritized, indices: jax.Array, errors: jax.Array, alpha: float, eps: float
) -> Prioritized:
    """New priorities p = |errors| + eps for the slots `indices` (B,) (TD errors, or C51's
    cross-entropy); the sum tree stores p^alpha."""
    priority = jnp.abs(errors).astype(jnp.float32) + eps
    tree = sumtree.update(per.tree, indices, priority**alpha)
    return Prioritized(buffer=per.buffer, tree=tree, max_priority=jnp.maximum(per.max_priority, jnp.max(priority)))


def linear_beta(env_steps: jax.Array, beta_start: float, anneal_steps: int) -> jax.Array:
    """() float32 importance exponent, from `beta_start` at step 0 linearly to 1 at `anneal_steps`."""
    frac = jnp.clip(env_steps.astype(jnp.float32) / max(anneal_steps, 1), 0.0, 1.0)
    return beta_start + (1.0 - beta_start) * frac


def can_sample(buffer: Buffer, batch_size: int) -> jax.Array:
    """() bool: at least `batch_size` transitions stored."""
    return buffer.size >= batch_size


def can_sample_two_bucket(buckets: TwoBucket, batch_size: int) -> jax.Array:
    """() bool: at least `batch_size` transitions stored in the two buckets together."""
    return buckets.win.size + buckets.lose.size >= batch_size


@dataclasses.dataclass(frozen=True)
class Replay:
    """One replay kind as pure functions of its buffer pytree; `make_replay` builds it from the
    config, so the loop calls these without knowing the kind. B = replay.batch_size, N the rows
    of an insert.

        init(example)                            one transition, no batch axis -> an empty buffer
        add(buffer, batch, mask)                 insert batch (leaves (N, ...)) where mask (N,) bool
                                                 is set (all if None)
        sample(buffer, key, env_steps)           -> (batch (leaves (B, ...)), (B,) int32 slots,
                                                 (B,) float32 importance weights); slots 0 and
                                                 weights 1 where sampling is uniform
        update_priorities(buffer, slots, errors) the slots' new priorities from (B,) errors (the
                                                 agent's info["errors"]); the buffer itself where
                                                 sampling is uniform
        can_sample(buffer)                       () bool: enough stored for a batch
    """

    init: Callable[[Any], Any]
    add: Callable[[Any, Any, jax.Array | None], Any]
    sample: Callable[[Any, jax.Array, jax.Array], tuple[Any, jax.Array, jax.Array]]
    update_priorities: Callable[[Any, jax.Array, jax.Array], Any]
    can_sample: Callable[[Any], jax.Array]


def make_replay(cfg: Config) -> Replay:
    """The replay of `cfg.replay.kind` ("uniform", "two_bucket" or "prioritized") with its sizes
    and exponents bound; prioritised replay anneals beta over `replay.beta_steps` env steps (0:
    the whole run, `train.total_env_steps`)."""
    r = cfg.replay
    size = r.batch_size

    def uniform_sample(draw: Callable) -> Callable:
        def sample(buffer, key, env_steps):
            del env_steps
            return draw(buffer, key, size), jnp.zeros((size,), jnp.int32), jnp.ones((size,), jnp.float32)

        return sample

    def keep_priorities(buffer, indices, errors):
        del indices, errors
        return buffer

    if r.kind == "two_bucket":
        return Replay(init=lambda example: init_two_bucket(example, r.capacity, r.win_capacity),
                      add=add_two_bucket, sample=uniform_sample(sample_two_bucket),
                      update_priorities=keep_priorities,
                      can_sample=lambda buckets: can_sample_two_bucket(buckets, size))
    if r.kind == "prioritized":
        anneal_steps = r.beta_steps or cfg.train.total_env_steps

        def sample(per, key, env_steps):
            return sample_prioritized(per, key, size, linear_beta(env_steps, r.beta_start, anneal_steps))

        return Replay(init=lambda example: init_prioritized(example, r.capacity),
                      add=lambda per, batch, mask: add_prioritized(per, batch, r.alpha, mask), sample=sample,
                      update_priorities=lambda per, indices, errors: update_priorities(
                          per, indices, errors, r.alpha, r.priority_eps),
                      can_sample=lambda per: can_sample(per.buffer, size))
    return Replay(init=lambda example: init_buffer(example, r.capacity), add=add_batch,
                  sample=uniform_sample(sample_uniform), update_priorities=keep_priorities,
                  can_sample=lambda buffer: can_sample(buffer, size))


@pytree_dataclass
class NStepWindow:
    """The last n one-step transitions of each of N envs, oldest first: leaves (n, N, ...).

    `done` (n, N) bool marks steps where an episode ended (terminated or truncated); `pushed`
    counts steps pushed, so the first n - 1 iterations emit nothing.
    """

    steps: Transition
    done: jax.Array
    pushed: jax.Array  # () int32


def init_nstep(example_batch: Transition, n: int) -> NStepWindow:
    """An empty window for batches shaped like `example_batch` (leaves (N, ...))."""
    steps = jax.tree.map(lambda x: jnp.zeros((n,) + x.shape, x.dtype), example_batch)
    done = jnp.zeros((n,) + example_batch.reward_t.shape, bool)
    return NStepWindow(steps=steps, done=done, pushed=jnp.zeros((), jnp.int32))


def push_nstep(
    window: NStepWindow, batch: Transition, done: jax.Array, gamma: jax.Array
) -> tuple[NStepWindow, Transition, jax.Array]:
    """Push one batch of one-step transitions; return the window, the n-step transitions that
    start at the oldest step, and a (N,) bool mask of which are valid.

    For a window of steps k = 0 .. n-1 the return is sum_{k <= m} gamma^k r_k, where m is the
    first step whose episode ended (n - 1 if none). It bootstraps from that step's `obs_t` with
    `discount_t` = gamma^m d_m, so a learner's gamma * discount_t is gamma^(m+1) d_m: zero after a
    termination, a bootstrap from the final observation after a truncation.
    """
    n = window.done.shape[0]
    steps = jax.tree.map(lambda w, x: jnp.concatenate([w[1:], x[None]]), window.steps, batch)
    dones = jnp.concatenate([window.done[1:], done[None]])
    # alive[k]: no episode end before step k, so step k belongs to the oldest step's episode.
    ended_before = jnp.cumsum(dones.astype(jnp.int32), axis=0) - dones.astype(jnp.int32)
    alive = (ended_before == 0).astype(jnp.float32)  # (n, N)
    powers = gamma ** jnp.arange(n, dtype=jnp.float32)
    ret = jnp.sum(alive * powers[:, None] * steps.reward_t, axis=0)
    last = jnp.sum(alive, axis=0).astype(jnp.int32) - 1  # m, the last step counted, (N,)
    pick = lambda x: jnp.take_along_axis(x, last.reshape((1, -1) + (1,) * (x.ndim - 2)), axis=0)[0]
    out = Transition(
        obs_tm1=steps.obs_tm1[0],
        action=steps.action[0],
        reward_t=ret,
        obs_t=pick(steps.obs_t),
        discount_t=pick(steps.discount_t) * gamma ** last.astype(jnp.float32),
    )
    pushed = window.pushed + 1
    valid = jnp.broadcast_to(pushed >= n, done.shape)
    return NStepWindow(steps=steps, done=dones, pushed=jnp.minimum(pushed, n)), out, valid
