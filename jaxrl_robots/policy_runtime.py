"""An exported greedy policy run with numpy alone, for small CPUs (a Raspberry Pi) without jax.

This module imports only numpy and the standard library (Python >= 3.9, numpy >= 1.19), so a
robot needs nothing else:

    from jaxrl_robots.policy_runtime import Policy
    policy = Policy.load("policy.npz")
    action = policy.act(obs)               # obs (obs_dim,) float32 -> int

The file (written by `jaxrl_robots.export`; read with `allow_pickle=False`) is an `.npz` archive:

    meta             () unicode, JSON text: format, framework, env, action, network, config, check
    layer{i}/w       (in, out) float32      i = 0 .. L-1; layer L-1 is the linear output layer
    layer{i}/b       (out,) float32
    layer{i}/scale   (out,) float32         hidden layers only, when network.layer_norm is true
    layer{i}/offset  (out,) float32
    head/support     (num_atoms,) float32   "c51" head only: the return of each atom

The forward pass is `jaxrl_robots.nets.apply_mlp`'s, in float32: each hidden layer is affine, then
layer norm (epsilon `network.layer_norm_eps`) when on, then ReLU; the output layer is affine.
Head "q": the outputs are the Q-values. Head "c51": the num_actions * num_atoms outputs are logits
laid out action-major, (num_actions, num_atoms); p = softmax over atoms, Q(a) = sum_k p[a, k] z_k.
"""

from __future__ import annotations

import dataclasses
import json
import zipfile
from pathlib import Path

import numpy as np

FORMAT = "jaxrl-robots-policy-1"
HEADS = ("q", "c51")
ACTIVATIONS = ("relu",)
_ZERO, _ONE = np.float32(0.0), np.float32(1.0)


class PolicyFileError(ValueError):
    """The file is not an exported policy, or not one this runtime runs; the message says why."""


@dataclasses.dataclass(frozen=True)
class Layer:
    """One affine layer; `scale` and `offset` are set on hidden layers with layer norm."""

    w: np.ndarray  # (in, out) float32
    b: np.ndarray  # (out,) float32
    scale: np.ndarray | None = None  # (out,) float32
    offset: np.ndarray | None = None  # (out,) float32


def layer_arrays(layers: list[Layer]) -> dict[str, np.ndarray]:
    """The file's weight arrays by name (`layer{i}/w`, ...) for `layers`."""
    arrays = {}
    for i, layer in enumerate(layers):
        for name in ("w", "b", "scale", "offset"):
            value = getattr(layer, name)
            if value is not None:
                arrays[f"layer{i}/{name}"] = value
    return arrays


def _hidden_into(layer: Layer, x: np.ndarray, h: np.ndarray, eps: np.float32, inv_width: np.float32) -> None:
    """h = relu(layer_norm(x @ w + b)) in place; x (..., in), h (..., out) float32."""
    np.matmul(x, layer.w, out=h)
    np.add(h, layer.b, out=h)
    if layer.scale is not None:
        # nets.layer_norm: (h - mean) * rsqrt(var + eps) * scale + offset, var = mean((h - mean)^2).
        # ufunc.reduce and, for one observation, a dot product and scalars rather than np.mean /
        # np.var: the same float32 sums without their Python layers (most of a call's time).
        if h.ndim == 1:
            np.subtract(h, np.add.reduce(h) * inv_width, out=h)
            np.multiply(h, _ONE / np.sqrt(np.dot(h, h) * inv_width + eps), out=h)
        else:
            np.subtract(h, np.add.reduce(h, axis=-1, keepdims=True) * inv_width, out=h)
            var = np.add.reduce(np.square(h), axis=-1, keepdims=True) * inv_width
            np.multiply(h, _ONE / np.sqrt(var + eps), out=h)
        np.multiply(h, layer.scale, out=h)
        np.add(h, layer.offset, out=h)
    np.maximum(h, _ZERO, out=h)


class Policy:
    """A greedy policy over discrete actions from an exported file; see `Policy.load`.

    Single observations run on buffers allocated at load time, so `act(obs)` allocates almost
    nothing; a `Policy` is therefore not safe to call from several threads at once.
    """

    def __init__(self, layers: list[Layer], meta: dict, support: np.ndarray | None = None):
        network = meta["network"]
        self.meta = meta
        self.obs_dim = int(layers[0].w.shape[0])
        self.num_actions = int(meta["action"]["num_actions"])
        self.head = network["head"]["type"]
        self._layers = layers
        self._eps = np.float32(network["layer_norm_eps"])
        self._inv_widths = [np.float32(1.0 / layer.w.shape[1]) for layer in layers]
        self._support = support
        # Buffers of the single-observation path: one per layer output, then the head's.
        self._buffers = [np.empty(layer.w.shape[1], np.float32) for layer in layers]
        self._q = np.empty(self.num_actions, np.float32)
        if self.head == "c51":
            num_atoms = support.shape[0]
            self._logits = self._buffers[-1].reshape(self.num_actions, num_atoms)  # a view, action-major
            self._probs = np.empty((self.num_actions, num_atoms), np.float32)
            self._max = np.empty((self.num_actions, 1), np.float32)
            self._sum = np.empty((self.num_actions, 1), np.float32)

    @classmethod
    def load(cls, path: str | Path) -> Policy:
        """Read an exported policy file; refuses, with `PolicyFileError`, anything it cannot run."""
        path = Path(path)
        if not path.is_file():
            raise PolicyFileError(f"policy file {str(path)!r} does not exist")
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {name: data[name] for name in data.files}
        except (OSError, ValueError, zipfile.BadZipFile, EOFError, AttributeError) as err:
            reason = str(err).split(" Use allow_pickle")[0]
            raise PolicyFileError(f"policy file {str(path)!r} is corrupt or not an .npz archive ({reason})") from None
        return cls.from_arrays(arrays, source=str(path))

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], source: str = "<arrays>") -> Policy:
        """A policy from the file's arrays by name (the `meta` JSON text included); checks them all."""
        meta = _read_meta(arrays, source)
        network = meta["network"]
        sizes = network["sizes"]
        layers = []
        for i in range(len(sizes) - 1):
            fan_in, fan_out = sizes[i], sizes[i + 1]
            norm = network["layer_norm"] and i < len(sizes) - 2
            shapes = {"w": (fan_in, fan_out), "b": (fan_out,), **({"scale": (fan_out,), "offset": (fan_out,)}
                                                                     if norm else {})}
            layers.append(Layer(**{name: _array(arrays, f"layer{i}/{name}", shape, source)
                                   for name, shape in shapes.items()}))
        head = network["head"]
        support = None
        if head["type"] == "c51":
            support = _array(arrays, "head/support", (head["num_atoms"],), source)
        expected = set(layer_arrays(layers)) | {"meta"} | ({"head/support"} if support is not None else set())
        extra = sorted(set(arrays) - expected)
        if extra:
            raise PolicyFileError(f"policy file {source!r} has arrays this runtime does not use: {', '.join(extra)}")
        return cls(layers, meta, support)

    def _output_into(self, x: np.ndarray, buffers: list[np.ndarray]) -> np.ndarray:
        """The MLP output for x (..., obs_dim) in `buffers` (one per layer); returns the last buffer."""
        # zip stops at the hidden layers; no strict= (Python 3.10+): the runtime runs on 3.9 too.
        for layer, h, inv_width in zip(self._layers[:-1], buffers, self._inv_widths):  # noqa: B905
            _hidden_into(layer, x, h, self._eps, inv_width)
            x = h
        out = buffers[-1]
        np.matmul(x, self._layers[-1].w, out=out)
        np.add(out, self._layers[-1].b, out=out)
        return out

    def _q_one(self, obs: np.ndarray) -> np.ndarray:
        """(A,) float32 Q-values of one (obs_dim,) observation, in a buffer the next call overwrites."""
        out = self._output_into(obs, self._buffers)
        if self.head == "q":
            return out
        # Softmax over atoms as jax.nn.softmax (shift by the max), then the expectation over z.
        np.maximum.reduce(self._logits, axis=-1, keepdims=True, out=self._max)
        np.subtract(self._logits, self._max, out=self._probs)
        np.exp(self._probs, out=self._probs)
        np.add.reduce(self._probs, axis=-1, keepdims=True, out=self._sum)
        np.divide(self._probs, self._sum, out=self._probs)
        return np.matmul(self._probs, self._support, out=self._q)

    def _q_batch(self, obs: np.ndarray) -> np.ndarray:
        """(B, A) float32 Q-values of (B, obs_dim) observations, in fresh arrays."""
        buffers = [np.empty((obs.shape[0], layer.w.shape[1]), np.float32) for layer in self._layers]
        out = self._output_into(obs, buffers)
        if self.head == "q":
            return out
        logits = out.reshape(obs.shape[0], self.num_actions, -1)
        probs = np.exp(logits - np.maximum.reduce(logits, axis=-1, keepdims=True))
        probs /= np.add.reduce(probs, axis=-1, keepdims=True)
        return probs @ self._support

    def _as_obs(self, obs) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float32)
        if obs.ndim not in (1, 2) or obs.shape[-1] != self.obs_dim:
            raise ValueError(f"obs has shape {obs.shape}; this policy takes ({self.obs_dim},) or (B, {self.obs_dim})")
        return obs

    def q_values(self, obs) -> np.ndarray:
        """Q-values: obs (obs_dim,) or (B, obs_dim) -> (num_actions,) or (B, num_actions) float32."""
        obs = self._as_obs(obs)
        return self._q_one(obs).copy() if obs.ndim == 1 else self._q_batch(obs)

    def act(self, obs) -> int | np.ndarray:
        """Greedy action (first of ties, as jnp.argmax): obs (obs_dim,) -> int; (B, obs_dim) -> (B,) int32."""
        obs = self._as_obs(obs)
        if obs.ndim == 1:
            return int(self._q_one(obs).argmax())
        return np.argmax(self._q_batch(obs), axis=-1).astype(np.int32)


def _read_meta(arrays: dict[str, np.ndarray], source: str) -> dict:
    text = arrays.get("meta")
    if text is None or text.ndim != 0 or text.dtype.kind != "U":
        raise PolicyFileError(f"policy file {source!r} has no `meta` JSON text; is it an exported policy?")
    try:
        meta = json.loads(text.item())
    except ValueError as err:
        raise PolicyFileError(f"policy file {source!r}: its meta is not valid JSON ({err})") from None
    found = meta.get("format") if isinstance(meta, dict) else None
    if found != FORMAT:
        raise PolicyFileError(f"policy file {source!r} has format {found!r}; this runtime reads {FORMAT!r}")
    try:
        network, head, num_actions = meta["network"], meta["network"]["head"], meta["action"]["num_actions"]
        sizes = network["sizes"]
        layer_norm, eps, activation = network["layer_norm"], network["layer_norm_eps"], network["activation"]
    except (KeyError, TypeError) as err:
        raise PolicyFileError(f"policy file {source!r}: its meta lacks {err}") from None
    if not (isinstance(sizes, list) and len(sizes) >= 2 and all(isinstance(s, int) and s >= 1 for s in sizes)):
        raise PolicyFileError(f"policy file {source!r}: network.sizes = {sizes!r} is not a list of widths")
    if activation not in ACTIVATIONS:
        raise PolicyFileError(f"policy file {source!r}: network.activation = {activation!r}; this runtime runs "
                              f"{', '.join(ACTIVATIONS)}")
    if not isinstance(layer_norm, bool) or not isinstance(eps, (int, float)):
        raise PolicyFileError(f"policy file {source!r}: network.layer_norm / layer_norm_eps are malformed")
    kind = head.get("type") if isinstance(head, dict) else None
    if kind not in HEADS:
        raise PolicyFileError(f"policy file {source!r}: network.head.type = {kind!r}; this runtime runs "
                              f"{', '.join(HEADS)}")
    atoms = head.get("num_atoms", 1) if kind == "c51" else 1
    if not isinstance(atoms, int) or atoms < 1 or sizes[-1] != num_actions * atoms:
        raise PolicyFileError(f"policy file {source!r}: output width {sizes[-1]} does not fit {num_actions} "
                              f"actions x {atoms} atoms of head {kind!r}")
    return meta


def _array(arrays: dict[str, np.ndarray], name: str, shape: tuple[int, ...], source: str) -> np.ndarray:
    if name not in arrays:
        raise PolicyFileError(f"policy file {source!r} lacks array {name!r}")
    x = arrays[name]
    if x.dtype != np.float32 or x.shape != tuple(shape):
        raise PolicyFileError(f"policy file {source!r}: {name} is {x.shape} {x.dtype}, the network needs "
                              f"{tuple(shape)} float32")
    return np.ascontiguousarray(x)
