"""MLP init and apply: shapes, the PyTorch-style uniform init per layer, layer norm; the branched
MLP (a shared trunk, one scalar head per output): shapes, independent heads, and the plain MLP it
equals when it forks at the last hidden layer; the dueling network: its streams, the identity
Q = V + A - mean(A) against a numpy computation, and the plain MLP it folds into."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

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


init_dueling = jax.jit(nets.init_dueling, static_argnums=(1, 2))
apply_dueling = jax.jit(nets.apply_dueling)


def test_dueling_network_has_a_trunk_and_two_streams_each_with_its_own_last_hidden_layer():
    params = init_dueling(jax.random.key(0), (5, 16, 8, 4), True)
    assert [layer["w"].shape for layer in params["trunk"]] == [(5, 16)]
    assert [layer["w"].shape for layer in params["value"]] == [(16, 8), (8, 1)]
    assert [layer["w"].shape for layer in params["advantage"]] == [(16, 8), (8, 4)]
    assert [set(layer) for layer in params["value"]] == [{"w", "b", "scale", "offset"}, {"w", "b"}]
    assert not np.allclose(np.asarray(params["value"][0]["w"]), np.asarray(params["advantage"][0]["w"]))
    one_hidden = init_dueling(jax.random.key(0), (5, 16, 4), False)
    assert one_hidden["trunk"] == [] and one_hidden["value"][0]["w"].shape == (5, 16)


def test_dueling_q_is_value_plus_centred_advantage_as_computed_in_numpy():
    params = init_dueling(jax.random.key(1), (3, 8, 6, 5), False)
    x = np.asarray(jax.random.normal(jax.random.key(2), (7, 3)))
    relu = lambda z: np.maximum(z, 0.0)  # noqa: E731
    np_params = jax.tree.map(np.asarray, params)
    h = relu(x @ np_params["trunk"][0]["w"] + np_params["trunk"][0]["b"])
    v_hidden = relu(h @ np_params["value"][0]["w"] + np_params["value"][0]["b"])
    a_hidden = relu(h @ np_params["advantage"][0]["w"] + np_params["advantage"][0]["b"])
    value = v_hidden @ np_params["value"][1]["w"] + np_params["value"][1]["b"]  # (7, 1)
    advantage = a_hidden @ np_params["advantage"][1]["w"] + np_params["advantage"][1]["b"]  # (7, 5)
    expected = value + advantage - advantage.mean(axis=1, keepdims=True)
    q = np.asarray(apply_dueling(params, jnp.asarray(x)))
    np.testing.assert_allclose(q, expected, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(q.mean(axis=1), value[:, 0], rtol=1e-5, atol=1e-5)  # mean_a Q = V


def test_dueling_network_folds_into_a_plain_mlp_of_the_same_function():
    for sizes in ((4, 8, 6, 3), (4, 12, 5)):
        params = init_dueling(jax.random.key(3), sizes, False)
        folded = nets.fold_dueling(params)
        widths = (sizes[0], *sizes[1:-2], 2 * sizes[-2], sizes[-1])
        assert [layer["w"].shape for layer in folded] == list(zip(widths[:-1], widths[1:], strict=True))
        x = 3.0 * jax.random.normal(jax.random.key(4), (50, sizes[0]))
        np.testing.assert_allclose(np.asarray(jax.jit(nets.apply_mlp)(folded, x)), np.asarray(apply_dueling(params, x)),
                                   rtol=1e-5, atol=1e-5)


def test_a_dueling_network_with_layer_norm_does_not_fold():
    params = init_dueling(jax.random.key(5), (4, 8, 3), True)
    with pytest.raises(ValueError, match="layer norm"):
        nets.fold_dueling(params)
