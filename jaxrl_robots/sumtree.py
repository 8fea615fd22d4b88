"""A sum tree over a fixed number of non-negative float32 priorities, as one JAX array.

The tree is stored heap-style in `nodes` of shape (2 L,), where L is the number of leaves rounded
up to a power of two: node 1 is the root, node i has children 2i and 2i+1, leaf j is node L + j
(node 0 is unused). Every internal node is recomputed from its two children whenever a leaf
below it changes, never updated by adding a difference, so float32 round-off cannot build up
over millions of updates.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs_mjx.core import pytree_dataclass, static_field


@pytree_dataclass
class SumTree:
    nodes: jax.Array  # (2 L,) float32
    size: int = static_field()  # leaves in use (the replay capacity), <= L


def num_leaves(size: int) -> int:
    """L: `size` rounded up to a power of two (at least 1)."""
    return 1 << max(size - 1, 0).bit_length()


def depth(tree: SumTree) -> int:
    return num_leaves(tree.size).bit_length() - 1


def init(size: int) -> SumTree:
    """A tree of `size` zero priorities."""
    if size < 1:
        raise ValueError(f"a sum tree needs at least one leaf, got size={size}")
    return SumTree(nodes=jnp.zeros((2 * num_leaves(size),), jnp.float32), size=size)


def total(tree: SumTree) -> jax.Array:
    """() float32: the sum of all priorities."""
    return tree.nodes[1]


def leaves(tree: SumTree) -> jax.Array:
    """(size,) float32: the priorities."""
    first = num_leaves(tree.size)
    return tree.nodes[first:first + tree.size]


def update(tree: SumTree, index: jax.Array, priority: jax.Array, mask: jax.Array | None = None) -> SumTree:
    """Set the priorities of leaves `index` (B,) int32 to `priority` (B,), where `mask` (B,) is set.

    Repeated indices keep one of their values (which one is unspecified); the sums stay exact
    for whatever was kept, because parents are recomputed from their children level by level.
    """
    first = num_leaves(tree.size)
    keep = jnp.ones(index.shape, bool) if mask is None else mask
    leaf = jnp.where(keep, first + index, 2 * first)  # 2 L is out of range: dropped
    nodes = tree.nodes.at[leaf].set(priority.astype(jnp.float32), mode="drop")
    node = jnp.where(keep, first + index, first)  # a dropped row recomputes leaf 0's ancestors: harmless

    def level(_, carry):  # a loop, not unrolled: one small body to compile, updated in place
        nodes, node = carry
        node = node // 2
        return nodes.at[node].set(nodes[2 * node] + nodes[2 * node + 1]), node

    nodes, _ = jax.lax.fori_loop(0, depth(tree), level, (nodes, node))
    return SumTree(nodes=nodes, size=tree.size)


def find(tree: SumTree, mass: jax.Array) -> jax.Array:
    """Leaves whose prefix-sum interval holds `mass` (B,): the smallest j with sum_{i<=j} p_i > mass.

    Never returns a zero-priority leaf while the total is positive: where round-off would send the
    descent into an empty subtree it takes the other child, and `mass` beyond the total ends in
    the last positive leaf.
    """

    def level(_, carry):
        node, mass = carry
        left, right = 2 * node, 2 * node + 1
        left_sum, right_sum = tree.nodes[left], tree.nodes[right]
        go_right = ((mass >= left_sum) & (right_sum > 0)) | (left_sum <= 0)
        return jnp.where(go_right, right, left), jnp.where(go_right, mass - left_sum, mass)

    node, _ = jax.lax.fori_loop(0, depth(tree), level, (jnp.ones(mass.shape, jnp.int32), mass))
    return jnp.minimum(node - num_leaves(tree.size), tree.size - 1)


def sample_stratified(tree: SumTree, key: jax.Array, batch_size: int) -> jax.Array:
    """(batch_size,) int32 leaves drawn with probability p_j / total: one uniform draw in each of
    `batch_size` equal slices of the total mass (Schaul et al. 2016, Appendix B.2.1)."""
    u = jax.random.uniform(key, (batch_size,), jnp.float32)
    mass = (jnp.arange(batch_size, dtype=jnp.float32) + u) * (total(tree) / batch_size)
    return find(tree, mass)
