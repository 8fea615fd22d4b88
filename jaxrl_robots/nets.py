"""Multi-layer perceptrons, plain and branched, as (init, apply) pure functions on dict pytrees.

Params of an MLP are a list of layers, each `{"w": (in, out), "b": (out,)}`, plus
`{"scale": (out,), "offset": (out,)}` on hidden layers when layer norm is on. A branched MLP
(one scalar head per output, e.g. per action dimension) is `{"trunk": [hidden layers shared by
all outputs], "heads": (one MLP per output, ending in a (., 1) layer, ...)}`. A dueling MLP
(Wang et al. 2016) is `{"trunk": [hidden layers but the last], "value": MLP ending in (., 1),
"advantage": MLP ending in (., num_actions)}`, each stream with its own last hidden layer.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp

Params = Any
LAYER_NORM_EPS = 1e-5


def init_layers(key: jax.Array, pairs: Sequence[tuple[int, int]], norms: Sequence[bool]) -> list:
    """Affine layers of shapes `pairs` = ((fan_in, fan_out), ...), weights and biases each
    Uniform(-1/sqrt(fan_in), 1/sqrt(fan_in)) (PyTorch's default for linear layers); layer i gets
    layer norm params when norms[i].

    All layers are cut from one uniform draw: each separate draw adds a threefry hash to the
    compiled program, and on a CPU those cost about 0.1-0.2 s of compile time apiece.
    """
    counts = [fan_in * fan_out + fan_out for fan_in, fan_out in pairs]
    unit = jax.random.uniform(key, (sum(counts),), jnp.float32, -1.0, 1.0)
    layers, start = [], 0
    for (fan_in, fan_out), count, norm in zip(pairs, counts, norms, strict=True):
        flat = unit[start:start + count] / jnp.sqrt(jnp.float32(fan_in))
        start += count
        layer = {"w": flat[: fan_in * fan_out].reshape(fan_in, fan_out), "b": flat[fan_in * fan_out:]}
        if norm:
            layer["scale"] = jnp.ones((fan_out,), jnp.float32)
            layer["offset"] = jnp.zeros((fan_out,), jnp.float32)
        layers.append(layer)
    return layers


def init_mlp(key: jax.Array, sizes: Sequence[int], layer_norm: bool = False) -> Params:
    """Params for an MLP with layer widths `sizes` = (in, hidden..., out); layer norm (when on) on
    the hidden layers, never on the linear output layer. Init as `init_layers`."""
    pairs = list(zip(sizes[:-1], sizes[1:], strict=True))
    return init_layers(key, pairs, [layer_norm and i < len(pairs) - 1 for i in range(len(pairs))])


def init_branched(key: jax.Array, sizes: Sequence[int], branch_layer: int, layer_norm: bool = False) -> Params:
    """Params for an MLP that forks after its `branch_layer`-th hidden layer into one sub-network
    per output: sizes = (in, h_1, ..., h_L, num_outputs), 1 <= branch_layer <= L.

    The trunk is hidden layers 1..k (k = branch_layer), shared; each of the num_outputs heads has
    its own hidden layers k+1..L and a (h_L, 1) linear output. Layer norm (when on) on every
    hidden layer, trunk and heads. With k = L each head is one column of the output layer, the
    plain MLP's function. One uniform draw for all layers, as `init_layers`.
    """
    *widths, num_outputs = sizes
    if not 1 <= branch_layer <= len(widths) - 1:
        raise ValueError(f"branch_layer = {branch_layer}: must be in [1, {len(widths) - 1}] for hidden widths "
                         f"{tuple(widths[1:])}")
    trunk_pairs = list(zip(widths[:branch_layer], widths[1:branch_layer + 1], strict=True))
    head_sizes = (*widths[branch_layer:], 1)
    head_pairs = list(zip(head_sizes[:-1], head_sizes[1:], strict=True))
    head_norms = [layer_norm] * (len(head_pairs) - 1) + [False]
    layers = init_layers(key, trunk_pairs + head_pairs * num_outputs,
                         [layer_norm] * len(trunk_pairs) + head_norms * num_outputs)
    heads = layers[branch_layer:]
    return {"trunk": layers[:branch_layer],
            "heads": tuple(heads[j * len(head_pairs):(j + 1) * len(head_pairs)] for j in range(num_outputs))}


def init_dueling(key: jax.Array, sizes: Sequence[int], layer_norm: bool = False) -> Params:
    """Params for a dueling Q network: sizes = (in, h_1, ..., h_L, num_actions), L >= 1.

    The trunk is hidden layers 1..L-1 (empty when L = 1); the value and the advantage stream each
    have their own hidden layer L and a linear output, (h_L, 1) and (h_L, num_actions). Layer norm
    (when on) on every hidden layer. One uniform draw for all layers, as `init_layers`.
    """
    *widths, num_actions = sizes
    if len(widths) < 2:
        raise ValueError(f"a dueling network needs at least one hidden layer, got sizes {tuple(sizes)}")
    trunk_pairs = list(zip(widths[:-2], widths[1:-1], strict=True))
    stream_in, width = widths[-2], widths[-1]
    stream_pairs = [(stream_in, width), (width, 1), (stream_in, width), (width, num_actions)]
    layers = init_layers(key, trunk_pairs + stream_pairs,
                         [layer_norm] * len(trunk_pairs) + [layer_norm, False, layer_norm, False])
    k = len(trunk_pairs)
    return {"trunk": layers[:k], "value": layers[k:k + 2], "advantage": layers[k + 2:]}


def restrict_inputs(layer: dict, visible: jax.Array, num_obs: int) -> dict:
    """A first layer `{"w": (fan_in, out), "b": (out,)}` whose inputs start with `num_obs` observation
    features, redrawn as if only the first `visible` of those existed.

    The weights on observation features visible .. num_obs - 1 become 0 (a learner that feeds those
    features as 0 keeps them there: their gradient is 0, and so is Adam's step). The other weights
    and the bias are scaled by sqrt(fan_in / (fan_in - (num_obs - visible))), so that they are drawn as
    `init_layers` would draw them for the smaller fan-in. `visible`: () float32, traced (a sweep may
    vary it); visible = num_obs gives the layer back unchanged.
    """
    fan_in = layer["w"].shape[0]
    rows = jnp.arange(fan_in, dtype=jnp.float32)
    keep = (rows < visible) | (rows >= num_obs)  # later rows (e.g. a critic's action) are kept
    scale = jnp.sqrt(fan_in / (fan_in - (num_obs - visible)))
    return {**layer, "w": jnp.where(keep[:, None], layer["w"] * scale, 0.0), "b": layer["b"] * scale}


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


def apply_branched(params: Params, x: jax.Array) -> jax.Array:
    """Branched ReLU MLP (`init_branched`): the shared trunk, then each head on the trunk's output,
    their scalar outputs side by side. x: (..., in) -> (..., num_outputs); batched over leading axes."""
    for layer in params["trunk"]:
        x = apply_hidden(layer, x)
    return jnp.concatenate([apply_mlp(head, x) for head in params["heads"]], axis=-1)


def apply_dueling(params: Params, x: jax.Array) -> jax.Array:
    """Dueling Q-values (`init_dueling`): Q(s, a) = V(s) + A(s, a) - mean_b A(s, b), the mean making
    V and A identifiable. x: (..., in) -> (..., num_actions); batched over leading axes."""
    for layer in params["trunk"]:
        x = apply_hidden(layer, x)
    advantage = apply_mlp(params["advantage"], x)
    return apply_mlp(params["value"], x) + advantage - jnp.mean(advantage, axis=-1, keepdims=True)


def fold_dueling(params: Params) -> list:
    """The plain MLP (a list of layers for `apply_mlp`) that computes the same function as a dueling
    network without layer norm: its last hidden layer is the two streams' hidden layers side by side
    (width 2 h_L), and its output layer maps them to V + A - mean(A), which is linear in them.
    Raises ValueError for a network with layer norm (the streams' norms do not concatenate)."""
    value, advantage = params["value"], params["advantage"]
    if any("scale" in layer for layer in (*params["trunk"], value[0], advantage[0])):
        raise ValueError("a dueling network with layer norm has no plain-MLP form")
    hidden = {"w": jnp.concatenate([value[0]["w"], advantage[0]["w"]], axis=1),
              "b": jnp.concatenate([value[0]["b"], advantage[0]["b"]])}
    centred_w = advantage[1]["w"] - jnp.mean(advantage[1]["w"], axis=1, keepdims=True)
    num_actions = centred_w.shape[1]
    out = {"w": jnp.concatenate([jnp.tile(value[1]["w"], (1, num_actions)), centred_w], axis=0),
           "b": value[1]["b"] + advantage[1]["b"] - jnp.mean(advantage[1]["b"])}
    return [*params["trunk"], hidden, out]
