"""Multi-layer perceptrons as (init, apply) pure functions on dict pytrees.

Params of an MLP are a list of layers, each `{"w": (in, out), "b": (out,)}`, plus
`{"scale": (out,), "offset": (out,)}` on hidden layers when layer norm is on.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp

Params = Any
LAYER_NORM_EPS = 1e-5


def init_linear(key: jax.Array, fan_in: int, fan_out: int) -> dict:
    """Uniform(-1/sqrt(fan_in), 1/sqrt(fan_in)) weights and biases (PyTorch's default)."""
    key_w, key_b = jax.random.split(key)
    bound = 1.0 / jnp.sqrt(fan_in)
    return {
        "w": jax.random.uniform(key_w, (fan_in, fan_out), jnp.float32, -bound, bound),
        "b": jax.random.uniform(key_b, (fan_out,), jnp.float32, -bound, bound),
    }


def init_mlp(key: jax.Array, sizes: Sequence[int], layer_norm: bool = False) -> Params:
    """Params for an MLP with layer widths `sizes` = (in, hidden..., out)."""
    keys = jax.random.split(key, len(sizes) - 1)
    layers = []
    for i, (key_layer, fan_in, fan_out) in enumerate(zip(keys, sizes[:-1], sizes[1:], strict=True)):
        layer = init_linear(key_layer, fan_in, fan_out)
        if layer_norm and i < len(sizes) - 2:
            layer["scale"] = jnp.ones((fan_out,), jnp.float32)
            layer["offset"] = jnp.zeros((fan_out,), jnp.float32)
        layers.append(layer)
    return layers


def layer_norm(x: jax.Array, scale: jax.Array, offset: jax.Array) -> jax.Array:
    """Normalise the last axis to zero mean, unit variance, then scale and shift."""
    mean = jnp.mean(x, axis=-1, keepdims=True)
    var = jnp.var(x, axis=-1, keepdims=True)
    return (x - mean) * jax.lax.rsqrt(var + LAYER_NORM_EPS) * scale + offset


def apply_hidden(layer: dict, x: jax.Array) -> jax.Array:
    """One hidden layer: affine, optional layer norm, ReLU."""
    h = x @ layer["w"] + layer["b"]
    if "scale" in layer:
        h = layer_norm(h, layer["scale"], layer["offset"])
    return jax.nn.relu(h)


def apply_mlp(params: Params, x: jax.Array) -> jax.Array:
    """ReLU MLP with a linear output layer. x: (..., in) -> (..., out); batched over leading axes."""
    for layer in params[:-1]:
        x = apply_hidden(layer, x)
    return x @ params[-1]["w"] + params[-1]["b"]
