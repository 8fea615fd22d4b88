"""MLP init and apply: shapes, the PyTorch-style uniform init per layer, layer norm; the branched
MLP (a shared trunk, one scalar head per output): shapes, independent heads, and the plain MLP it
equals when it forks at the last hidden layer."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxrl_robots import nets


def test_init_mlp_shapes_and_uniform_bounds_per_layer():
    sizes = (6, 512, 256, 3)
    params = nets.init_mlp(jax.random.key(0), sizes)
    assert [p["w"].shape for p in params] == [(6, 512), (512, 256), (256, 3)]
    assert [p["b"].shape for p in params] == [(512,), (256,), (3,)]
    for layer, fan_in in zip(params, sizes[:-1], strict=True):
        bound = 1 / np.sqrt(fan_in)
        for x in (np.asarray(layer["w"]), np.asarray(layer["b"])):
            assert np.all(np.abs(x) <= bound)
        w = np.asarray(layer["w"])
        # Uniform(-b, b): mean 0, std b / sqrt(3); with >= 768 draws these hold to a few percent.
        np.testing.assert_allclose(w.std(), bound / np.sqrt(3), rtol=0.1)
        assert abs(w.mean()) < 0.1 * bound
    # Layers are cut from different parts of the draw, not copies of one another.
    first, second = np.asarray(params[0]["w"])[:6, :3] * np.sqrt(6), np.asarray(params[1]["w"])[:6, :3] * np.sqrt(512)
    assert not np.allclose(first, second)


def test_init_mlp_depends_on_the_key_and_adds_layer_norm_to_hidden_layers_only():
    a = nets.init_mlp(jax.random.key(0), (4, 8, 2), layer_norm=True)
    b = nets.init_mlp(jax.random.key(1), (4, 8, 2), layer_norm=True)
    assert not np.array_equal(np.asarray(a[0]["w"]), np.asarray(b[0]["w"]))
    assert set(a[0]) == {"w", "b", "scale", "offset"} and set(a[1]) == {"w", "b"}


def test_apply_mlp_is_relu_hidden_and_linear_output():
    params = [{"w": jnp.asarray([[1.0, -1.0]]), "b": jnp.asarray([0.0, 0.5])}, {"w": jnp.asarray([[2.0], [3.0]]),
                                                                                  "b": jnp.asarray([-1.0])}]
    # x = 2: hidden relu(2, -1.5) = (2, 0) -> 2*2 + 0 - 1 = 3; x = -1: relu(-1, 1.5) = (0, 1.5) -> 4.5 - 1 = 3.5
    out = np.asarray(nets.apply_mlp(params, jnp.asarray([[2.0], [-1.0]])))
    np.testing.assert_allclose(out, [[3.0], [3.5]])


# One compiled program per network rather than one per eager op (seconds on 2 CPU cores).
init_branched = jax.jit(nets.init_branched, static_argnums=(1, 2, 3))
apply_branched = jax.jit(nets.apply_branched)


def test_branched_mlp_has_a_shared_trunk_and_one_scalar_head_per_output():
    params = init_branched(jax.random.key(0), (5, 16, 16, 16, 8, 4, 2), 3, True)
    assert [layer["w"].shape for layer in params["trunk"]] == [(5, 16), (16, 16), (16, 16)]
    assert len(params["heads"]) == 2
    for head in params["heads"]:
        assert [layer["w"].shape for layer in head] == [(16, 8), (8, 4), (4, 1)]
        assert [set(layer) for layer in head] == [{"w", "b", "scale", "offset"}] * 2 + [{"w", "b"}]
    assert all(set(layer) == {"w", "b", "scale", "offset"} for layer in params["trunk"])
    # The heads are separate draws, each with its layer's PyTorch bound.
    first, second = (np.asarray(h[0]["w"]) for h in params["heads"])
    assert not np.allclose(first, second) and np.abs(first).max() <= 1 / np.sqrt(16)
    assert apply_branched(params, jnp.ones((3, 5))).shape == (3, 2)


def test_branched_heads_are_independent_after_the_fork():
    params = init_branched(jax.random.key(1), (4, 8, 8, 6, 2), 2, True)
    x = jax.random.normal(jax.random.key(2), (16, 4))
    grads = jax.jit(jax.grad(lambda p: jnp.sum(nets.apply_branched(p, x)[:, 0])))(params)
    assert all(not np.any(np.asarray(g)) for g in jax.tree.leaves(grads["heads"][1]))
    assert all(np.any(np.asarray(g)) for g in jax.tree.leaves(grads["heads"][0]))
    assert np.any(np.asarray(grads["trunk"][0]["w"]))  # the trunk is shared: head 0 trains it too


def test_branched_mlp_forking_at_the_last_hidden_layer_is_the_plain_mlp():
    """With k = L each head is one column of the output layer: the same function as `apply_mlp`
    on the trunk plus those columns side by side."""
    params = init_branched(jax.random.key(3), (4, 8, 6, 3), 2, False)
    assert all(len(head) == 1 for head in params["heads"])
    output = {"w": jnp.concatenate([h[0]["w"] for h in params["heads"]], axis=1),
              "b": jnp.concatenate([h[0]["b"] for h in params["heads"]])}
    x = jax.random.normal(jax.random.key(4), (10, 4))
    np.testing.assert_allclose(np.asarray(apply_branched(params, x)),
                               np.asarray(jax.jit(nets.apply_mlp)([*params["trunk"], output], x)), rtol=1e-6, atol=1e-6)
