"""An exported greedy policy run with numpy alone, for small CPUs (a Raspberry Pi) without jax.

This module imports only numpy and the standard library (Python >= 3.9, numpy >= 1.19), so a
robot needs nothing else:

    from jaxrl_robots.policy_runtime import Policy
    policy = Policy.load("policy.npz")
    action = policy.act(obs)               # obs (obs_dim,) float32 -> int (discrete actions)
                                           # or (action_dim,) float32 in [low, high] (box actions)

The file (written by `jaxrl_robots.export`; read with `allow_pickle=False`) is an `.npz` archive:

    meta             () unicode, JSON text: format, framework, env, action, network, config, check
    layer{i}/w       (in, out) float32      i = 0 .. L-1; layer L-1 is the linear output layer
    layer{i}/b       (out,) float32
    layer{i}/scale   (out,) float32         hidden layers only, when network.layer_norm is true
    layer{i}/offset  (out,) float32
    head/support     (num_atoms,) float32   "c51" head only: the return of each atom

A branched network (`network.branch_layer` = k >= 1, "actor" head only; absent or 0: none) has
`layer{i}/...` for the shared hidden layers i = 0 .. k-1 only, and for each output j its own
layers i = k .. L-1 as `branch{j}/layer{i}/w`, `/b` (and `/scale`, `/offset` on its hidden
layers), with the widths of `network.sizes` except that each branch's last layer has width 1.

The forward pass is `jaxrl_robots.nets.apply_mlp`'s (branched: `nets.apply_branched`'s), in
float32: each hidden layer is affine, then layer norm (epsilon `network.layer_norm_eps`) when on,
then ReLU; the output layer is affine (branched: the branches' outputs side by side).
Head "q": the outputs are the Q-values. Head "c51": the num_actions * num_atoms outputs are logits
laid out action-major, (num_actions, num_atoms); p = softmax over atoms, Q(a) = sum_k p[a, k] z_k.
Head "actor" (action type "box", a DDPG-family actor): the action_dim outputs x are squashed onto
the bounds, a = (high + low) / 2 + (high - low) / 2 * tanh(x).

A robot must never act on garbage: `load` refuses a file with a non-finite weight
(`PolicyFileError`), and `act` / `q_values` raise ValueError on an observation holding NaN or inf
(which would otherwise come out as action 0, or NaN).
"""

from __future__ import annotations

import dataclasses
import json
import math
import zipfile
from pathlib import Path

import numpy as np

FORMAT = "jaxrl-robots-policy-1"
HEADS = ("q", "c51", "actor")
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


def layer_arrays(layers: list[Layer], branches: list[list[Layer]] = ()) -> dict[str, np.ndarray]:
    """The file's weight arrays by name for `layers` (`layer{i}/w`, ...) and, for a branched
    network, the `branches` after them (`branch{j}/layer{i}/w`, ..., i from len(layers) on)."""
    arrays = {}
    named = [(f"layer{i}", layer) for i, layer in enumerate(layers)]
    named += [(f"branch{j}/layer{len(layers) + i}", layer) for j, branch in enumerate(branches)
              for i, layer in enumerate(branch)]
    for prefix, layer in named:
        for name in ("w", "b", "scale", "offset"):
            value = getattr(layer, name)
            if value is not None:
                arrays[f"{prefix}/{name}"] = value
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
    """A greedy policy from an exported file: discrete actions (Q or C51 head) or box actions (an
    actor head); see `Policy.load`.

    Single observations run on buffers allocated at load time, so `act(obs)` allocates almost
    nothing; a `Policy` is therefore not safe to call from several threads at once.
    """

    def __init__(self, layers: list[Layer], meta: dict, support: np.ndarray | None = None,
                 branches: list[list[Layer]] = ()):
        network, action = meta["network"], meta["action"]
        self.meta = meta
        self.obs_dim = int(layers[0].w.shape[0])
        self.action_type = action["type"]
        self.head = network["head"]["type"]
        self.num_actions = int(action["num_actions"]) if self.action_type == "discrete" else None
        self.action_dim = len(action["low"]) if self.action_type == "box" else None
        if self.action_type == "box":
            low, high = np.asarray(action["low"], np.float32), np.asarray(action["high"], np.float32)
            self._centre, self._half = (high + low) / np.float32(2), (high - low) / np.float32(2)
        self._layers = layers  # without branches: all layers, the output layer last; with: the shared trunk
        self._branches = [list(branch) for branch in branches]
        self._hidden = layers if self._branches else layers[:-1]
        self._eps = np.float32(network["layer_norm_eps"])
        self._inv_widths = [np.float32(1.0 / layer.w.shape[1]) for layer in self._hidden]
        self._branch_inv_widths = [[np.float32(1.0 / layer.w.shape[1]) for layer in branch[:-1]]
                                   for branch in self._branches]
        self._support = support
        # Buffers of the single-observation path: one per hidden layer, then the outputs'; with
        # branches, also one per branch layer.
        self._buffers = self._new_buffers(())
        self._branch_buffers = self._new_branch_buffers(())
        self._q = np.empty(self.num_actions or 0, np.float32)
        self._finite = np.empty(self.obs_dim, bool)
        if self.head == "c51":
            num_atoms = support.shape[0]
            self._logits = self._buffers[-1].reshape(self.num_actions, num_atoms)  # a view, action-major
            self._probs = np.empty((self.num_actions, num_atoms), np.float32)
            self._max = np.empty((self.num_actions, 1), np.float32)
            self._sum = np.empty((self.num_actions, 1), np.float32)

    def _new_buffers(self, batch: tuple[int, ...]) -> list[np.ndarray]:
        """Outputs of the hidden layers outside any branch, then of the network: (*batch, width) float32 each."""
        outputs = self._layers[-1].w.shape[1] if not self._branches else len(self._branches)
        return [np.empty(batch + (layer.w.shape[1],), np.float32) for layer in self._hidden] + [
            np.empty(batch + (outputs,), np.float32)]

    def _new_branch_buffers(self, batch: tuple[int, ...]) -> list[list[np.ndarray]]:
        return [[np.empty(batch + (layer.w.shape[1],), np.float32) for layer in branch] for branch in self._branches]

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
        num_layers, branch_layer = len(sizes) - 1, network.get("branch_layer", 0)

        def read(prefix: str, i: int, fan_out: int) -> Layer:
            fan_in = sizes[i]
            norm = network["layer_norm"] and i < num_layers - 1
            shapes = {"w": (fan_in, fan_out), "b": (fan_out,), **({"scale": (fan_out,), "offset": (fan_out,)}
                                                                     if norm else {})}
            return Layer(**{name: _array(arrays, f"{prefix}/{name}", shape, source) for name, shape in shapes.items()})

        layers = [read(f"layer{i}", i, sizes[i + 1]) for i in range(branch_layer or num_layers)]
        branches = [[read(f"branch{j}/layer{i}", i, 1 if i == num_layers - 1 else sizes[i + 1])
                     for i in range(branch_layer, num_layers)] for j in range(sizes[-1] if branch_layer else 0)]
        head = network["head"]
        support = None
        if head["type"] == "c51":
            support = _array(arrays, "head/support", (head["num_atoms"],), source)
        expected = (set(layer_arrays(layers, branches)) | {"meta"}
                    | ({"head/support"} if support is not None else set()))
        extra = sorted(set(arrays) - expected)
        if extra:
            raise PolicyFileError(f"policy file {source!r} has arrays this runtime does not use: {', '.join(extra)}")
        named = {**layer_arrays(layers, branches), **({"head/support": support} if support is not None else {})}
        bad = sorted(name for name, x in named.items() if not np.all(np.isfinite(x)))
        if bad:
            raise PolicyFileError(f"policy file {source!r} holds non-finite weights (NaN or inf) in "
                                  f"{', '.join(bad)}: the run it came from diverged")
        return cls(layers, meta, support, branches)

    def _output_into(self, x: np.ndarray, buffers: list[np.ndarray], branch_buffers: list[list[np.ndarray]]
                     ) -> np.ndarray:
        """The network's outputs for x (..., obs_dim) in `buffers` (one per hidden layer outside
        any branch, then the outputs') and `branch_buffers`; returns the last buffer."""
        # zip stops at the shorter list; no strict= (Python 3.10+): the runtime runs on 3.9 too.
        for layer, h, inv_width in zip(self._hidden, buffers, self._inv_widths):  # noqa: B905
            _hidden_into(layer, x, h, self._eps, inv_width)
            x = h
        out = buffers[-1]
        if not self._branches:
            np.matmul(x, self._layers[-1].w, out=out)
            np.add(out, self._layers[-1].b, out=out)
            return out
        for j, (branch, hs, inv_widths) in enumerate(zip(self._branches, branch_buffers,  # noqa: B905
                                                         self._branch_inv_widths)):
            y = x
            for layer, h, inv_width in zip(branch[:-1], hs, inv_widths):  # noqa: B905
                _hidden_into(layer, y, h, self._eps, inv_width)
                y = h
            last = hs[-1]  # (..., 1)
            np.matmul(y, branch[-1].w, out=last)
            np.add(last, branch[-1].b, out=last)
            out[..., j] = last[..., 0]
        return out

    def _output_one(self, obs: np.ndarray) -> np.ndarray:
        """The outputs of one (obs_dim,) observation, in a buffer the next call overwrites."""
        return self._output_into(obs, self._buffers, self._branch_buffers)

    def _output_batch(self, obs: np.ndarray) -> np.ndarray:
        """The (B, outputs) outputs of (B, obs_dim) observations, in fresh arrays."""
        batch = (obs.shape[0],)
        return self._output_into(obs, self._new_buffers(batch), self._new_branch_buffers(batch))

    def _q_one(self, obs: np.ndarray) -> np.ndarray:
        """(A,) float32 Q-values of one (obs_dim,) observation, in a buffer the next call overwrites."""
        out = self._output_one(obs)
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
        out = self._output_batch(obs)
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
        # A NaN sensor reading would otherwise come out as action 0 (discrete) or NaN (box).
        finite = np.isfinite(obs, out=self._finite) if obs.ndim == 1 else np.isfinite(obs)
        if not finite.all():
            where = np.argwhere(~finite)[0].tolist()
            raise ValueError(f"obs holds a non-finite value (NaN or inf) at index {where}; refusing to act on it")
        return obs

    def q_values(self, obs) -> np.ndarray:
        """Q-values: obs (obs_dim,) or (B, obs_dim) -> (num_actions,) or (B, num_actions) float32.
        Discrete actions only: an actor has none (ValueError)."""
        if self.head == "actor":
            raise ValueError("this policy is an actor (box actions): it has no Q-values; use act(obs)")
        obs = self._as_obs(obs)
        return self._q_one(obs).copy() if obs.ndim == 1 else self._q_batch(obs)

    def act(self, obs) -> int | np.ndarray:
        """Greedy action. Discrete (first of ties, as jnp.argmax): obs (obs_dim,) -> int;
        (B, obs_dim) -> (B,) int32. Box: (obs_dim,) -> (action_dim,), (B, obs_dim) -> (B,
        action_dim) float32 in [low, high], a fresh array either way."""
        obs = self._as_obs(obs)
        if self.head == "actor":
            out = self._output_one(obs) if obs.ndim == 1 else self._output_batch(obs)
            return self._centre + self._half * np.tanh(out)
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
        network, head, action = meta["network"], meta["network"]["head"], meta["action"]
        sizes = network["sizes"]
        layer_norm, eps, activation = network["layer_norm"], network["layer_norm_eps"], network["activation"]
        action_type = action["type"]
        num_actions = action["num_actions"] if action_type == "discrete" else None
        low, high = (action["low"], action["high"]) if action_type == "box" else (None, None)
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
    wanted_action = "box" if kind == "actor" else "discrete"
    if action_type != wanted_action:
        raise PolicyFileError(f"policy file {source!r}: action.type = {action_type!r} with head {kind!r}; "
                              f"that head needs {wanted_action!r} actions")
    if kind == "actor":
        is_number = lambda v: isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)  # noqa: E731
        bounds_ok = (isinstance(low, list) and isinstance(high, list) and len(low) == len(high) == sizes[-1]
                     and all(is_number(v) for v in low + high) and all(lo <= hi for lo, hi in zip(low, high)))  # noqa: B905
        if not bounds_ok:
            raise PolicyFileError(f"policy file {source!r}: action.low / action.high must be {sizes[-1]} finite "
                                  f"bounds each, low <= high, for the output width {sizes[-1]}")
    else:
        atoms = head.get("num_atoms", 1) if kind == "c51" else 1
        if not isinstance(atoms, int) or atoms < 1 or sizes[-1] != num_actions * atoms:
            raise PolicyFileError(f"policy file {source!r}: output width {sizes[-1]} does not fit {num_actions} "
                                  f"actions x {atoms} atoms of head {kind!r}")
    branch_layer = network.get("branch_layer", 0)
    if not (isinstance(branch_layer, int) and not isinstance(branch_layer, bool)
            and 0 <= branch_layer <= len(sizes) - 2 and (branch_layer == 0 or kind == "actor")):
        raise PolicyFileError(f"policy file {source!r}: network.branch_layer = {branch_layer!r}; must be 0, or with "
                              f"head 'actor' in [1, {len(sizes) - 2}] (the hidden layers)")
    return meta


def _array(arrays: dict[str, np.ndarray], name: str, shape: tuple[int, ...], source: str) -> np.ndarray:
    if name not in arrays:
        raise PolicyFileError(f"policy file {source!r} lacks array {name!r}")
    x = arrays[name]
    if x.dtype != np.float32 or x.shape != tuple(shape):
        raise PolicyFileError(f"policy file {source!r}: {name} is {x.shape} {x.dtype}, the network needs "
                              f"{tuple(shape)} float32")
    return np.ascontiguousarray(x)
