"""MLP init and apply: shapes, the PyTorch-style uniform init per layer, layer norm."""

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
