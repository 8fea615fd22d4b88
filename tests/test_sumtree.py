"""The sum tree and proportional prioritised replay against plain numpy references.

Properties (hypothesis): after any sequence of batched updates (repeated indices, zeros, tiny
float32 values) the leaves match a numpy array that got the same writes, and every internal node
is exactly the float32 sum of its children; `find` picks the leaf whose prefix-sum interval holds
the mass and never a zero-priority leaf; sampling frequencies follow p / sum p. Then the
prioritised buffer: new rows at the largest priority, wrap-around resets an overwritten slot,
priorities from TD errors, and importance weights against the formula of Schaul et al.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxrl_robots import replay, sumtree

SIZES = (1, 3, 8, 13)  # powers of two and not; few shapes, so few compilations
update = jax.jit(sumtree.update)
find = jax.jit(sumtree.find)

priority_values = st.one_of(
    st.just(0.0),
    st.floats(1e-30, 1e-20),  # tiny but normal float32
    st.floats(1e-3, 1e3),
)


@st.composite
def update_sequences(draw):
    size = draw(st.sampled_from(SIZES))
    rounds = draw(st.integers(1, 4))
    seq = []
    for _ in range(rounds):
        index = draw(st.lists(st.integers(0, size - 1), min_size=4, max_size=4))
        value = draw(st.lists(priority_values, min_size=4, max_size=4))
        mask = draw(st.lists(st.booleans(), min_size=4, max_size=4))
        seq.append((np.asarray(index, np.int32), np.asarray(value, np.float32), np.asarray(mask)))
    return size, seq


def _check_internal_sums(tree: sumtree.SumTree):
    nodes = np.asarray(tree.nodes)
    first = sumtree.num_leaves(tree.size)
    for i in range(1, first):
        assert nodes[i] == np.float32(nodes[2 * i] + nodes[2 * i + 1]), (i, nodes)
    assert np.all(nodes[first + tree.size:] == 0)  # padding leaves stay empty


@settings(max_examples=40, deadline=None)
@given(update_sequences())
def test_updates_match_reference_and_internal_nodes_are_exact_sums(case):
    size, seq = case
    tree = sumtree.init(size)
    reference = np.zeros(size, np.float32)
    for index, value, mask in seq:
        tree = update(tree, jnp.asarray(index), jnp.asarray(value), jnp.asarray(mask))
        got = np.asarray(sumtree.leaves(tree))
        for j in set(index[mask].tolist()):
            candidates = value[mask & (index == j)]
            assert got[j] in candidates, (j, got[j], candidates)
            reference[j] = got[j]
        np.testing.assert_array_equal(got, reference)
        _check_internal_sums(tree)
    np.testing.assert_allclose(float(sumtree.total(tree)), reference.astype(np.float64).sum(), rtol=1e-5)


def _tree_from(priorities: np.ndarray) -> sumtree.SumTree:
    tree = sumtree.init(len(priorities))
    return update(tree, jnp.arange(len(priorities), dtype=jnp.int32), jnp.asarray(priorities, jnp.float32))


@settings(max_examples=40, deadline=None)
@given(st.sampled_from(SIZES).flatmap(lambda n: st.lists(priority_values, min_size=n, max_size=n)))
def test_find_picks_the_interval_holding_the_mass_and_never_an_empty_leaf(values):
    p = np.asarray(values, np.float32)
    tree = _tree_from(p)
    total = float(sumtree.total(tree))
    if total == 0.0:
        return
    # Reference: the smallest j with cumsum_j > mass, for masses well inside an interval.
    cumsum = np.cumsum(p.astype(np.float64))
    big = np.flatnonzero(p / total > 1e-3)
    mid = cumsum[big] - 0.5 * p[big]
    # Padded with zero masses to max(SIZES) queries, so that `find` compiles once per tree size.
    padded = np.zeros(max(SIZES), np.float32)
    padded[:len(mid)] = mid
    np.testing.assert_array_equal(np.asarray(find(tree, jnp.asarray(padded)))[:len(mid)], big)
    # Any mass, including the total itself and a little beyond (round-off), lands on a p > 0 leaf.
    masses = np.concatenate([np.linspace(0.0, total, 64), [total, total * (1 + 1e-6), 0.0]]).astype(np.float32)
    leaves = np.asarray(find(tree, jnp.asarray(masses)))
    assert np.all((leaves >= 0) & (leaves < len(p)))
    assert np.all(p[leaves] > 0), (p, masses, leaves)


@pytest.mark.parametrize("priorities", [
    [1.0, 2.0, 3.0, 4.0, 0.0, 6.0, 7.0, 8.0],  # power of two, one empty leaf
    [5.0, 1e-30, 0.5, 3.0, 0.0, 0.0, 1.5, 2.0, 1.0, 0.25, 4.0, 1e-3, 7.0],  # 13 leaves, tiny and zero
])
def test_sampling_frequencies_follow_priorities(priorities):
    p = np.asarray(priorities, np.float32)
    tree = _tree_from(p)
    draws, batch = 400, 500
    keys = jax.random.split(jax.random.key(0), draws)
    idx = np.asarray(jax.jit(jax.vmap(lambda k: sumtree.sample_stratified(tree, k, batch)))(keys)).ravel()
    counts = np.bincount(idx, minlength=len(p))
    expected = p / p.sum()
    n = idx.size
    # Stratified draws vary less than independent ones, so a binomial 5-sigma band is loose enough.
    sigma = np.sqrt(n * expected * (1 - expected))
    assert np.all(np.abs(counts - n * expected) <= 5 * sigma + 1), (counts, n * expected)
    assert np.all(counts[p == 0] == 0)


def test_init_refuses_an_empty_tree():
    with pytest.raises(ValueError, match="at least one leaf"):
        sumtree.init(0)


# ---- prioritised replay --------------------------------------------------------------------

ALPHA = 0.5


def _rows(values) -> dict:
    return {"x": jnp.asarray(values, jnp.float32)}


add = jax.jit(replay.add_prioritized, static_argnames="alpha")
update_priorities = jax.jit(replay.update_priorities, static_argnames=("alpha", "eps"))
importance_weights = jax.jit(replay.importance_weights)


def test_new_rows_enter_at_the_largest_priority_and_wrap_around_resets_a_slot():
    per = replay.init_prioritized({"x": jnp.zeros(())}, capacity=5)
    per = add(per, _rows([0, 1, 2]), alpha=ALPHA)
    np.testing.assert_allclose(np.asarray(sumtree.leaves(per.tree)), [1, 1, 1, 0, 0])  # max starts at 1
    # TD errors 3 and 0.5 for slots 0 and 2: p = |td| + eps, the tree holds p^alpha.
    per = update_priorities(per, jnp.asarray([0, 2]), jnp.asarray([-3.0, 0.5]), alpha=ALPHA, eps=1e-6)
    np.testing.assert_allclose(np.asarray(sumtree.leaves(per.tree)), [3 ** 0.5, 1, 0.5 ** 0.5, 0, 0], rtol=1e-5)
    assert float(per.max_priority) == pytest.approx(3.0, rel=1e-5)
    # Four more rows: slots 3, 4, then wrap to 0 and 1; all at max^alpha = sqrt(3); slot 2 keeps its own.
    per = add(per, _rows([3, 4, 5, 6]), alpha=ALPHA)
    np.testing.assert_allclose(np.asarray(per.buffer.data["x"]), [5, 6, 2, 3, 4])
    np.testing.assert_allclose(np.asarray(sumtree.leaves(per.tree)), [3 ** 0.5] * 2 + [0.5 ** 0.5] + [3 ** 0.5] * 2,
                               rtol=1e-5)
    assert int(per.buffer.size) == 5 and int(per.buffer.position) == 2


def test_masked_rows_leave_the_tree_alone():
    per = replay.init_prioritized({"x": jnp.zeros(())}, capacity=4)
    per = jax.jit(replay.add_prioritized, static_argnames="alpha")(
        per, _rows([7, 8, 9]), alpha=ALPHA, mask=jnp.asarray([False, True, False]))
    np.testing.assert_allclose(np.asarray(sumtree.leaves(per.tree)), [1, 0, 0, 0])
    np.testing.assert_allclose(np.asarray(per.buffer.data["x"]), [8, 0, 0, 0])


def test_importance_weights_match_the_formula_and_stay_finite_with_tiny_priorities():
    per = replay.init_prioritized({"x": jnp.zeros(())}, capacity=4)
    per = add(per, _rows([0, 1, 2, 3]), alpha=1.0)
    per = update_priorities(per, jnp.arange(4), jnp.asarray([1.0, 2.0, 3.0, 4.0]), alpha=1.0, eps=1e-6)
    idx = jnp.asarray([0, 1, 3])
    beta = 0.7
    w = np.asarray(importance_weights(per, idx, jnp.float32(beta)))
    prob = (np.asarray([1.0, 2.0, 4.0]) + 1e-6) / (10 + 4e-6)
    expected = (4 * prob) ** -beta
    np.testing.assert_allclose(w, expected / expected.max(), rtol=1e-5)
    # A priority of 1e-30 next to ones of order 1: weights stay in (0, 1], no inf or nan.
    per = update_priorities(per, jnp.asarray([2]), jnp.asarray([0.0]), alpha=5.0, eps=1e-6)
    w = np.asarray(importance_weights(per, jnp.arange(4), jnp.float32(1.0)))
    assert np.all(np.isfinite(w)) and np.all(w > 0) and np.all(w <= 1) and w[2] == 1.0


def test_sample_prioritized_returns_the_rows_of_its_slots():
    per = replay.init_prioritized({"x": jnp.zeros(())}, capacity=8)
    per = add(per, _rows(np.arange(8) * 10.0), alpha=ALPHA)
    per = update_priorities(per, jnp.arange(8), jnp.asarray([0, 0, 0, 5.0, 0, 0, 0, 0]), alpha=ALPHA, eps=1e-6)
    batch, idx, w = jax.jit(replay.sample_prioritized, static_argnames="batch_size")(
        per, jax.random.key(0), batch_size=16, beta=jnp.float32(0.4))
    np.testing.assert_array_equal(np.asarray(batch["x"]), np.asarray(idx) * 10.0)
    assert np.mean(np.asarray(idx) == 3) > 0.9  # slot 3 holds almost all the mass
    assert w.shape == (16,)


def test_linear_beta_anneals_to_one():
    steps = jnp.asarray([0, 50, 100, 200])
    np.testing.assert_allclose(np.asarray(jax.vmap(lambda s: replay.linear_beta(s, 0.4, 100))(steps)),
                               [0.4, 0.7, 1.0, 1.0], rtol=1e-6)
