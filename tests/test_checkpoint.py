"""Checkpoints: exact round trips, atomic writes, and a `CheckpointError` for every bad file."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxrl_robots import checkpoint
from jaxrl_robots.checkpoint import CheckpointError


def make_tree():
    """Float, int and bool leaves, a scalar and a batched typed key, nested containers."""
    return {
        "params": {"w": jnp.arange(12, dtype=jnp.float32).reshape(3, 4) / 7.0, "b": jnp.full((4,), -0.5)},
        "count": jnp.int32(41),
        "steps": jnp.arange(5, dtype=jnp.int32) * 1000,
        "done": jnp.array([True, False, True]),
        "key": jax.random.key(3),
        "env_keys": jax.random.split(jax.random.key(4), 3),
        "pair": (jnp.float32(1.5), jnp.zeros((0, 2), jnp.float32)),
    }


def assert_trees_equal(a, b):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        assert x.dtype == y.dtype and x.shape == y.shape
        if jnp.issubdtype(x.dtype, jax.dtypes.prng_key):
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.fixture
def saved(tmp_path):
    path = tmp_path / "checkpoint.npz"
    checkpoint.save(path, make_tree(), meta={"chunk": 3, "wall_s": 1.25})
    return path


def assert_clean_error(err: pytest.ExceptionInfo, path, *words):
    message = str(err.value)
    assert str(path) in message and "\n" not in message, message
    assert any(w in message for w in words), message
    chained = err.value.__cause__ or (None if err.value.__suppress_context__ else err.value.__context__)
    assert chained is None, repr(chained)  # no numpy/zipfile traceback printed under ours


# ---- round trip ---------------------------------------------------------------------------


def test_round_trip_is_exact_for_every_leaf_kind(saved):
    assert_trees_equal(checkpoint.load(saved, make_tree()), make_tree())


def test_round_trip_into_an_eval_shape_template(saved):
    template = jax.eval_shape(make_tree)
    assert_trees_equal(checkpoint.load(saved, template), make_tree())


def test_loaded_key_draws_the_same_numbers(saved):
    loaded = checkpoint.load(saved, make_tree())
    np.testing.assert_array_equal(jax.random.uniform(loaded["key"], (4,)), jax.random.uniform(make_tree()["key"], (4,)))
    assert jnp.issubdtype(loaded["env_keys"].dtype, jax.dtypes.prng_key) and loaded["env_keys"].shape == (3,)


def test_meta_round_trips(saved):
    assert checkpoint.read_meta(saved) == {"chunk": 3, "wall_s": 1.25}


def test_save_without_meta_reads_back_an_empty_dict(tmp_path):
    checkpoint.save(tmp_path / "c.npz", {"x": jnp.ones(2)})
    assert checkpoint.read_meta(tmp_path / "c.npz") == {}


# ---- atomic writes ------------------------------------------------------------------------


def test_save_leaves_no_temporary_file(saved):
    assert sorted(p.name for p in saved.parent.iterdir()) == ["checkpoint.npz"]


def test_save_replaces_the_previous_checkpoint(saved):
    newer = jax.tree.map(lambda x: x, make_tree())
    newer["count"] = jnp.int32(99)
    checkpoint.save(saved, newer, meta={"chunk": 4})
    assert int(checkpoint.load(saved, make_tree())["count"]) == 99
    assert checkpoint.read_meta(saved) == {"chunk": 4}
    assert sorted(p.name for p in saved.parent.iterdir()) == ["checkpoint.npz"]


def test_kill_mid_write_keeps_the_previous_checkpoint(saved, monkeypatch):
    def savez_then_die(f, **arrays):
        f.write(b"PK\x03\x04 half of a zip")  # partial bytes of the new file, then the process "dies"
        raise KeyboardInterrupt

    monkeypatch.setattr(checkpoint.np, "savez", savez_then_die)
    newer = dict(make_tree(), count=jnp.int32(99))
    with pytest.raises(KeyboardInterrupt):
        checkpoint.save(saved, newer)
    monkeypatch.undo()

    assert_trees_equal(checkpoint.load(saved, make_tree()), make_tree())
    assert checkpoint.read_meta(saved) == {"chunk": 3, "wall_s": 1.25}
    # The next save succeeds over the stale temporary file and removes it.
    checkpoint.save(saved, newer)
    assert int(checkpoint.load(saved, make_tree())["count"]) == 99
    assert sorted(p.name for p in saved.parent.iterdir()) == ["checkpoint.npz"]


def test_kill_before_rename_keeps_the_previous_checkpoint(saved, monkeypatch):
    def die(src, dst):
        raise KeyboardInterrupt

    monkeypatch.setattr(checkpoint.os, "replace", die)
    with pytest.raises(KeyboardInterrupt):
        checkpoint.save(saved, dict(make_tree(), count=jnp.int32(99)))
    monkeypatch.undo()
    assert int(checkpoint.load(saved, make_tree())["count"]) == 41


# ---- bad files ----------------------------------------------------------------------------


def test_missing_file_raises_checkpoint_error(tmp_path):
    with pytest.raises(CheckpointError) as err:
        checkpoint.load(tmp_path / "none.npz", make_tree())
    assert_clean_error(err, tmp_path / "none.npz", "does not exist")


@pytest.mark.parametrize("keep", [0, 1, 10, 100, 0.5, -22, -1], ids=lambda k: f"keep={k}")
def test_truncated_file_raises_checkpoint_error(saved, keep):
    raw = saved.read_bytes()
    n = int(len(raw) * keep) if isinstance(keep, float) else keep % len(raw) if keep < 0 else keep
    saved.write_bytes(raw[:n])
    for read in (lambda: checkpoint.load(saved, make_tree()), lambda: checkpoint.read_meta(saved)):
        with pytest.raises(CheckpointError) as err:
            read()
        assert_clean_error(err, saved, "corrupt", "not a checkpoint")


@pytest.mark.parametrize("seed", range(4))
def test_random_bytes_raise_checkpoint_error(saved, seed):
    saved.write_bytes(np.random.default_rng(seed).bytes(2000))
    with pytest.raises(CheckpointError) as err:
        checkpoint.load(saved, make_tree())
    assert_clean_error(err, saved, "corrupt", "not a checkpoint")


def test_flipped_byte_in_leaf_data_raises_checkpoint_error(tmp_path):
    path = tmp_path / "c.npz"
    data = np.arange(256, dtype=np.float32)
    checkpoint.save(path, {"x": jnp.asarray(data)})
    raw = bytearray(path.read_bytes())
    at = raw.find(data.tobytes()) + 500
    raw[at] ^= 0xFF
    path.write_bytes(bytes(raw))
    with pytest.raises(CheckpointError) as err:
        checkpoint.load(path, {"x": jnp.zeros(256)})
    assert_clean_error(err, path, "corrupt")


def test_npz_without_header_raises_checkpoint_error(tmp_path):
    path = tmp_path / "other.npz"
    np.savez(path, leaf_0=np.arange(3))
    with pytest.raises(CheckpointError) as err:
        checkpoint.load(path, {"x": jnp.zeros(3)})
    assert_clean_error(err, path, "no header")


def test_bare_npy_array_raises_checkpoint_error(tmp_path):
    path = tmp_path / "array.npz"
    with open(path, "wb") as f:
        np.save(f, np.arange(3))
    with pytest.raises(CheckpointError) as err:
        checkpoint.load(path, {"x": jnp.zeros(3)})
    assert_clean_error(err, path, "not a checkpoint")


@pytest.mark.parametrize(
    "header",
    [b"not json {", b"\xff\xfe", b"[1, 2]", json.dumps({"format": "someone-else-1"}).encode(),
     json.dumps({"format": checkpoint.FORMAT}).encode()],
    ids=["not-json", "not-utf8", "not-an-object", "other-format", "no-structure"],
)
def test_bad_header_raises_checkpoint_error(tmp_path, header):
    path = tmp_path / "c.npz"
    np.savez(path, __header__=np.frombuffer(header, np.uint8), leaf_0=np.zeros(3, np.float32))
    for read in (lambda: checkpoint.load(path, {"x": jnp.zeros(3)}), lambda: checkpoint.read_meta(path)):
        with pytest.raises(CheckpointError) as err:
            read()
        assert_clean_error(err, path, "corrupt", "format")


# ---- template mismatch --------------------------------------------------------------------


def test_different_leaf_shape_raises_checkpoint_error(saved):
    template = make_tree()
    template["params"]["w"] = jnp.zeros((3, 5))
    with pytest.raises(CheckpointError) as err:
        checkpoint.load(saved, template)
    assert_clean_error(err, saved, "does not fit")
    assert "[3, 4]" in str(err.value) and "[3, 5]" in str(err.value)


def test_different_leaf_dtype_raises_checkpoint_error(saved):
    template = dict(make_tree(), count=jnp.float32(0))
    with pytest.raises(CheckpointError, match="does not fit.*int32.*float32"):
        checkpoint.load(saved, template)


def test_raw_key_data_in_place_of_a_typed_key_raises_checkpoint_error(saved):
    template = dict(make_tree(), key=jax.random.key_data(jax.random.key(0)))
    with pytest.raises(CheckpointError, match="does not fit"):
        checkpoint.load(saved, template)


@pytest.mark.parametrize(
    "change",
    [lambda t: dict(t, extra=jnp.zeros(())), lambda t: {k: v for k, v in t.items() if k != "done"},
     lambda t: dict(t, pair=list(t["pair"])), lambda t: dict(t, count=(t["count"],))],
    ids=["extra-leaf", "missing-leaf", "list-for-tuple", "leaf-becomes-tuple"],
)
def test_different_tree_raises_checkpoint_error(saved, change):
    with pytest.raises(CheckpointError) as err:
        checkpoint.load(saved, change(make_tree()))
    assert_clean_error(err, saved, "tree structure differs")
