"""Replay invariants: ring-buffer wrap-around, masked inserts, batches larger than the buffer,
sampling only filled slots, the `can_sample` boundary, and the two-bucket (win/lose) split.

Every transition carries an integer id (1, 2, ...; 0 marks a slot never written) in every leaf,
so a slot's content, and which bucket a sampled row came from, can be read back exactly.
Hypothesis is derandomized so the file is deterministic. Capacities and batch widths come from
small ranges, so wrapping happens often and the jitted functions compile for a few dozen shapes
only (each new shape costs a compile of ~0.15 s).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxrl_robots import replay
from jaxrl_robots.replay import Transition

SETTINGS = settings(max_examples=40, deadline=None, derandomize=True)

add_batch = jax.jit(replay.add_batch)
add_two_bucket = jax.jit(replay.add_two_bucket)
sample_uniform = jax.jit(replay.sample_uniform, static_argnums=2)
sample_two_bucket = jax.jit(replay.sample_two_bucket, static_argnums=2)

KEY = jax.random.key(0)


def _transitions(ids, rewards=None) -> Transition:
    """A batch of transitions whose every leaf encodes its id (rewards default to 0)."""
    ids = np.asarray(ids, np.float32)
    rewards = np.zeros_like(ids) if rewards is None else np.asarray(rewards, np.float32)
    return Transition(
        obs_tm1=jnp.asarray(np.stack([ids, -ids], axis=-1)),
        action=jnp.asarray(ids.astype(np.int32)),
        reward_t=jnp.asarray(rewards),
        obs_t=jnp.asarray(np.stack([2.0 * ids, ids], axis=-1)),
        discount_t=jnp.asarray(ids / 1000.0),
    )


EXAMPLE = jax.tree.map(lambda x: x[0], _transitions([0]))


def _ids(data: Transition) -> np.ndarray:
    """The id of each row, after checking that every leaf of the row agrees on it."""
    ids = np.asarray(data.action)
    expected = jax.tree.map(np.asarray, _transitions(ids, np.asarray(data.reward_t)))
    for got, want in zip(jax.tree.leaves(data), jax.tree.leaves(expected), strict=True):
        np.testing.assert_array_equal(np.asarray(got), want)
    return ids


def _reference_ring(capacity: int, batches, masks) -> tuple[list[int], int, int]:
    """Insert one kept transition at a time into a Python ring: (slot ids, position, size)."""
    slots, position, size = [0] * capacity, 0, 0
    for ids, mask in zip(batches, masks, strict=True):
        for i, keep in zip(ids, mask, strict=True):
            if keep:
                slots[position] = i
                position = (position + 1) % capacity
                size = min(size + 1, capacity)
    return slots, position, size


def _numbered(sizes) -> list[list[int]]:
    """Consecutive ids 1, 2, ... split into batches of the given sizes."""
    out, next_id = [], 1
    for n in sizes:
        out.append(list(range(next_id, next_id + n)))
        next_id += n
    return out


def _fill(buffer: replay.Buffer, batches, masks=None) -> replay.Buffer:
    for k, ids in enumerate(batches):
        mask = None if masks is None else jnp.asarray(masks[k])
        buffer = add_batch(buffer, _transitions(ids), mask)
    return buffer


# ---- ring buffer ---------------------------------------------------------------------------

# Widths below, equal to and above the capacity, and capacities that are not multiples of them.
CAPACITY = st.sampled_from([1, 2, 3, 5])
WIDTH = st.sampled_from([1, 2, 3])  # transitions per add_batch (N, one per env)


@SETTINGS
@given(capacity=CAPACITY, n=WIDTH, m=st.integers(1, 6))
def test_ring_holds_the_last_min_capacity_total_transitions_in_their_slots(capacity, n, m):
    batches = _numbered([n] * m)
    buffer = _fill(replay.init_buffer(EXAMPLE, capacity), batches)
    total = n * m
    held = min(capacity, total)
    assert int(buffer.size) == held
    assert int(buffer.position) == total % capacity
    # Transition k (0-based, in insertion order) was written to slot k mod capacity; the last
    # `held` of them are the ones not yet overwritten.
    expected = np.zeros(capacity, np.int32)
    for k in range(total - held, total):
        expected[k % capacity] = k + 1
    np.testing.assert_array_equal(_ids(buffer.data), expected)


@SETTINGS
@given(capacity=CAPACITY, n=WIDTH, data=st.data())
def test_masked_insert_keeps_only_masked_rows_in_batch_order(capacity, n, data):
    masks = data.draw(st.lists(st.lists(st.booleans(), min_size=n, max_size=n), min_size=1, max_size=6))
    batches = _numbered([n] * len(masks))
    buffer = _fill(replay.init_buffer(EXAMPLE, capacity), batches, masks)
    slots, position, size = _reference_ring(capacity, batches, masks)
    np.testing.assert_array_equal(_ids(buffer.data), slots)
    assert (int(buffer.position), int(buffer.size)) == (position, size)


def test_masked_insert_writes_kept_rows_to_consecutive_slots():
    buffer = replay.init_buffer(EXAMPLE, 6)
    buffer = add_batch(buffer, _transitions([1, 2, 3, 4, 5]), jnp.asarray([False, True, False, True, True]))
    np.testing.assert_array_equal(_ids(buffer.data), [2, 4, 5, 0, 0, 0])
    assert (int(buffer.position), int(buffer.size)) == (3, 3)
    buffer = add_batch(buffer, _transitions([6, 7, 8, 9]), jnp.asarray([True, True, False, True]))
    np.testing.assert_array_equal(_ids(buffer.data), [2, 4, 5, 6, 7, 9])
    assert (int(buffer.position), int(buffer.size)) == (0, 6)


def test_all_false_mask_changes_nothing():
    buffer = _fill(replay.init_buffer(EXAMPLE, 4), [[1, 2, 3]])
    after = add_batch(buffer, _transitions([4, 5]), jnp.zeros((2,), bool))
    np.testing.assert_array_equal(_ids(after.data), [1, 2, 3, 0])
    assert (int(after.position), int(after.size)) == (3, 3)


def test_no_mask_equals_all_true_mask():
    buffer = _fill(replay.init_buffer(EXAMPLE, 5), [[1, 2, 3]])
    batch = _transitions([4, 5, 6, 7])
    a = add_batch(buffer, batch)
    b = add_batch(buffer, batch, jnp.ones((4,), bool))
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@SETTINGS
@given(capacity=st.sampled_from([1, 3]), extra=st.sampled_from([1, 3]), start=st.integers(0, 5), data=st.data())
def test_batch_larger_than_capacity_keeps_its_last_kept_rows(capacity, extra, start, data):
    """N > capacity, from a partly filled buffer, with and without a mask: as if one at a time."""
    n = capacity + extra
    use_mask = data.draw(st.booleans(), label="use_mask")
    mask = data.draw(st.lists(st.booleans(), min_size=n, max_size=n), label="mask") if use_mask else [True] * n
    batches = _numbered([1] * start + [n])  # `start` single rows first, to move `position`
    masks = [[True]] * start + [mask]
    buffer = _fill(replay.init_buffer(EXAMPLE, capacity), batches[:-1])
    buffer = add_batch(buffer, _transitions(batches[-1]), jnp.asarray(mask) if use_mask else None)
    slots, position, size = _reference_ring(capacity, batches, masks)
    np.testing.assert_array_equal(_ids(buffer.data), slots)
    assert (int(buffer.position), int(buffer.size)) == (position, size)


def test_batch_larger_than_capacity_concrete():
    buffer = _fill(replay.init_buffer(EXAMPLE, 3), [[1]])  # position 1
    buffer = add_batch(buffer, _transitions([2, 3, 4, 5, 6, 7, 8]))
    # One at a time: 2->1, 3->2, 4->0, 5->1, 6->2, 7->0, 8->1; position (1 + 7) % 3 = 2.
    np.testing.assert_array_equal(_ids(buffer.data), [7, 8, 6])
    assert (int(buffer.position), int(buffer.size)) == (2, 3)


# ---- uniform sampling ----------------------------------------------------------------------


@SETTINGS
@given(capacity=CAPACITY, n=WIDTH, m=st.integers(1, 4))
def test_uniform_samples_come_only_from_filled_slots_and_cover_them(capacity, n, m):
    buffer = _fill(replay.init_buffer(EXAMPLE, capacity), _numbered([n] * m))
    held = set(_ids(buffer.data)) - {0}
    assert len(held) == min(capacity, n * m)
    sampled = _ids(sample_uniform(buffer, KEY, 2000))
    assert set(sampled) <= held
    # With at most 5 filled slots, 2000 draws miss one with probability < 5 (4/5)^2000.
    assert set(sampled) == held


def test_uniform_sample_indices_stay_below_size():
    buffer = _fill(replay.init_buffer(EXAMPLE, 10), [[1, 2, 3]])
    indices = np.asarray(jax.jit(replay.sample_indices, static_argnums=2)(buffer, KEY, 1000))
    assert indices.min() == 0 and indices.max() == 2


# ---- can_sample ----------------------------------------------------------------------------


@SETTINGS
@given(batch_size=st.integers(1, 4), spare=st.integers(0, 2))
def test_can_sample_is_true_from_batch_size_transitions_on(batch_size, spare):
    capacity = batch_size + spare
    buffer = replay.init_buffer(EXAMPLE, capacity)
    assert not bool(replay.can_sample(buffer, batch_size))
    buffer = _fill(buffer, _numbered([1] * (batch_size - 1)))  # one row at a time: one shape
    assert int(buffer.size) == batch_size - 1
    assert not bool(replay.can_sample(buffer, batch_size))
    buffer = _fill(buffer, [[batch_size]])
    assert bool(replay.can_sample(buffer, batch_size))
    buffer = _fill(buffer, [[0]] * (2 * capacity))  # wrapped: size stays at capacity
    assert int(buffer.size) == capacity
    assert bool(replay.can_sample(buffer, batch_size))


def test_can_sample_two_bucket_counts_both_buckets():
    buckets = replay.init_two_bucket(EXAMPLE, capacity=8, win_capacity=8)
    buckets = add_two_bucket(buckets, _transitions([1, 2, 3, 4, 5], [1, 1, 1, 1, 0]))
    assert (int(buckets.win.size), int(buckets.lose.size)) == (4, 1)
    assert bool(replay.can_sample_two_bucket(buckets, 5))
    assert not bool(replay.can_sample_two_bucket(buckets, 6))
    buckets = add_two_bucket(buckets, _transitions([6], [0]))
    assert bool(replay.can_sample_two_bucket(buckets, 6))


def test_two_bucket_batch_is_all_win_while_lose_is_empty():
    # A task whose every reward is positive never fills `lose`; the learner must still train.
    buckets = replay.init_two_bucket(EXAMPLE, capacity=8, win_capacity=8)
    for i in (1, 2, 3):
        buckets = add_two_bucket(buckets, _transitions([i], [1.0]))
    assert int(buckets.lose.size) == 0
    sampled = _ids(sample_two_bucket(buckets, KEY, 8))
    assert len(sampled) == 8 and set(sampled) <= {1, 2, 3}


# ---- two buckets ---------------------------------------------------------------------------

# The paper's rewards: +1 on success, 0 or -1 otherwise. (Where a reward strictly between 0 and
# 1 goes, e.g. an n-step return, is left to the n-step tests.)
REWARDS = st.sampled_from([-1.0, 0.0, 1.0])
TWO_BUCKET_WIDTH = 3


@SETTINGS
@given(
    capacity=st.sampled_from([1, 2, 4]),
    win_capacity=st.sampled_from([1, 3]),
    rewards=st.lists(st.lists(REWARDS, min_size=TWO_BUCKET_WIDTH, max_size=TWO_BUCKET_WIDTH), min_size=1, max_size=5),
)
def test_two_bucket_routes_reward_one_to_win_and_the_rest_to_lose(capacity, win_capacity, rewards):
    batches = _numbered([TWO_BUCKET_WIDTH] * len(rewards))
    buckets = replay.init_two_bucket(EXAMPLE, capacity, win_capacity)
    for ids, r in zip(batches, rewards, strict=True):
        buckets = add_two_bucket(buckets, _transitions(ids, r))
    wins = [[x == 1.0 for x in r] for r in rewards]
    loses = [[x != 1.0 for x in r] for r in rewards]
    for bucket, masks, cap in ((buckets.win, wins, win_capacity), (buckets.lose, loses, capacity)):
        slots, position, size = _reference_ring(cap, batches, masks)
        np.testing.assert_array_equal(_ids(bucket.data), slots)
        assert (int(bucket.position), int(bucket.size)) == (position, size)


@SETTINGS
@given(num_lose=st.integers(1, 6), num_win=st.integers(0, 4), batch_size=st.sampled_from([2, 5, 8]))
def test_two_bucket_batch_is_half_win_once_win_is_non_empty(num_lose, num_win, batch_size):
    ids = list(range(1, num_lose + num_win + 1))
    rewards = [0.0] * num_lose + [1.0] * num_win
    buckets = replay.init_two_bucket(EXAMPLE, capacity=8, win_capacity=8)
    for i, r in zip(ids, rewards, strict=True):  # one row at a time: one shape to compile
        buckets = add_two_bucket(buckets, _transitions([i], [r]))
    lose_ids, win_ids = set(ids[:num_lose]), set(ids[num_lose:])
    half = batch_size // 2
    for key in jax.random.split(KEY, 3):
        sampled = _ids(sample_two_bucket(buckets, key, batch_size))
        assert len(sampled) == batch_size
        # The first batch_size - half rows always come from lose; the last half from win when
        # win holds anything, else also from lose.
        assert set(sampled[: batch_size - half]) <= lose_ids
        assert set(sampled[batch_size - half :]) <= (win_ids if num_win else lose_ids)
        assert sum(i in win_ids for i in sampled) == (half if num_win else 0)


def test_two_bucket_switches_to_half_win_at_the_first_win():
    buckets = replay.init_two_bucket(EXAMPLE, capacity=8, win_capacity=8)
    for i, r in ((1, 0.0), (2, -1.0), (3, 0.0)):  # shapes as above, so nothing recompiles
        buckets = add_two_bucket(buckets, _transitions([i], [r]))
    sampled = _ids(sample_two_bucket(buckets, KEY, 8))
    assert set(sampled) <= {1, 2, 3}
    for i, r in ((4, 1.0), (5, 0.0)):
        buckets = add_two_bucket(buckets, _transitions([i], [r]))
    sampled = _ids(sample_two_bucket(buckets, KEY, 8))
    np.testing.assert_array_equal(sampled[4:], [4, 4, 4, 4])
    assert set(sampled[:4]) <= {1, 2, 3, 5}
