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


def init_mlp(key: jax.Array, sizes: Sequence[int], layer_norm: bool = False) -> Params:
    """Params for an MLP with layer widths `sizes` = (in, hidden..., out), each layer's weights and
    biases Uniform(-1/sqrt(fan_in), 1/sqrt(fan_in)) (PyTorch's default for linear layers).

    All layers are cut from one uniform draw: each separate draw adds a threefry hash to the
    compiled program, and on a CPU those cost about 0.1-0.2 s of compile time apiece.
    """
    pairs = list(zip(sizes[:-1], sizes[1:], strict=True))
    counts = [fan_in * fan_out + fan_out for fan_in, fan_out in pairs]
    unit = jax.random.uniform(key, (sum(counts),), jnp.float32, -1.0, 1.0)
    layers, start = [], 0
    for i, ((fan_in, fan_out), count) in enumerate(zip(pairs, counts, strict=True)):
        flat = unit[start:start + count] / jnp.sqrt(jnp.float32(fan_in))
        start += count
        layer = {"w": flat[: fan_in * fan_out].reshape(fan_in, fan_out), "b": flat[fan_in * fan_out:]}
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
