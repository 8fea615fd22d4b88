"""Adam against a float64 numpy reference (bias correction, global-norm clipping), global-norm
clipping itself, and the soft and periodic target updates.

The params tree has two leaves of different shapes, and the gradients change scale from step to
step, so that clipping changes the trajectory (Adam is nearly invariant to one constant scale).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxrl_robots import optim

B1, B2, EPS = 0.9, 0.999, 1e-8
LR = 0.01
# Global norms of the gradients of successive steps: clipping at MAX_NORM touches steps 0, 2, 4.
GRAD_NORMS = (8.0, 0.3, 2.5, 0.6, 4.0, 0.05)
MAX_NORM = 1.0


def _params() -> dict:
    return {
        "w": jnp.asarray([[0.5, -1.0, 0.25], [2.0, 0.0, -0.75]], jnp.float32),
        "b": jnp.asarray([0.1, -0.2, 0.3], jnp.float32),
    }


def _grads() -> list[dict]:
    """Gradients of varying direction (mixed signs) with global norms GRAD_NORMS."""
    rng = np.random.default_rng(0)
    out = []
    for norm in GRAD_NORMS:
        g = {"w": rng.normal(size=(2, 3)), "b": rng.normal(size=(3,))}
        scale = norm / np.sqrt(sum(np.sum(v**2) for v in g.values()))
        out.append({k: (v * scale).astype(np.float32) for k, v in g.items()})
    return out


def _reference_adam(
    params: dict, grads: list[dict], lr: float, max_norm: float | None, eps: float = EPS
) -> tuple[dict, list]:
    """Kingma and Ba, Algorithm 1, in float64, with the gradient clipped to `max_norm` first.

    Returns the final params and the list of (mu, nu) after each step.
    """
    p = {k: np.asarray(v, np.float64) for k, v in params.items()}
    m = {k: np.zeros_like(v) for k, v in p.items()}
    v = {k: np.zeros_like(x) for k, x in p.items()}
    moments = []
    for t, g32 in enumerate(grads, start=1):
        g = {k: np.asarray(x, np.float64) for k, x in g32.items()}
        if max_norm is not None:
            norm = np.sqrt(sum(np.sum(x**2) for x in g.values()))
            g = {k: x * min(1.0, max_norm / norm) for k, x in g.items()}
        for k in p:
            m[k] = B1 * m[k] + (1 - B1) * g[k]
            v[k] = B2 * v[k] + (1 - B2) * g[k] ** 2
            m_hat = m[k] / (1 - B1**t)
            v_hat = v[k] / (1 - B2**t)
            p[k] = p[k] - lr * m_hat / (np.sqrt(v_hat) + eps)
        moments.append(({k: x.copy() for k, x in m.items()}, {k: x.copy() for k, x in v.items()}))
    return p, moments


def _run_adam(params: dict, grads: list[dict], lr: float, max_norm: float | None, eps: float = EPS):
    """Our Adam for len(grads) steps, jitted with `lr` traced (as a sweep passes it)."""

    @jax.jit
    def run(params, grads, lr):
        state = optim.init_adam(params)
        for g in grads:
            params, state = optim.adam_update(g, state, params, lr, b1=B1, b2=B2, eps=eps, max_grad_norm=max_norm)
        return params, state

    return run(params, grads, jnp.float32(lr))


def _assert_tree_close(actual: dict, expected: dict, rtol: float, atol: float):
    assert set(actual) == set(expected)
    for k in expected:
        np.testing.assert_allclose(np.asarray(actual[k]), expected[k], rtol=rtol, atol=atol, err_msg=k)


# eps = 0.05 is of the size of sqrt(v_hat) for the smallest gradients, so adding it inside the
# square root instead of outside would change the answer well beyond the tolerance.
@pytest.mark.parametrize(
    "max_norm, eps", [(None, EPS), (MAX_NORM, EPS), (None, 0.05)], ids=["no_clip", "clip", "large_eps"]
)
def test_adam_matches_float64_reference(max_norm, eps):
    params, grads = _params(), _grads()
    new_params, state = _run_adam(params, grads, LR, max_norm, eps)
    expected, moments = _reference_adam(params, grads, LR, max_norm, eps)
    # Each step moves a coordinate by at most ~lr = 1e-2; float32 rounding is ~1e-7 per step.
    _assert_tree_close(new_params, expected, rtol=1e-5, atol=1e-6)
    mu, nu = moments[-1]
    _assert_tree_close(state.mu, mu, rtol=1e-5, atol=1e-8)
    _assert_tree_close(state.nu, nu, rtol=1e-5, atol=1e-10)
    assert int(state.count) == len(grads)


def test_clipping_changes_the_adam_trajectory():
    """The clipped and unclipped references differ here, so the test above can tell them apart."""
    params, grads = _params(), _grads()
    clipped, _ = _reference_adam(params, grads, LR, MAX_NORM)
    unclipped, _ = _reference_adam(params, grads, LR, None)
    assert max(np.max(np.abs(clipped[k] - unclipped[k])) for k in clipped) > 1e-3
    ours, _ = _run_adam(params, grads, LR, MAX_NORM)
    assert max(np.max(np.abs(np.asarray(ours[k]) - unclipped[k])) for k in ours) > 1e-3


def test_first_adam_step_is_lr_times_sign_by_bias_correction():
    """After one step m_hat = g and v_hat = g^2, so every coordinate moves by lr against sign(g).

    Without bias correction the move would be lr (1 - b1) / sqrt(1 - b2) ~ 3.16 lr.
    """
    params, grads = _params(), _grads()
    new_params, _ = _run_adam(params, grads[:1], LR, None)
    for k in params:
        step = np.asarray(params[k]) - np.asarray(new_params[k])
        np.testing.assert_allclose(step, LR * np.sign(grads[0][k]), rtol=1e-4, err_msg=k)


def test_init_adam_is_zero_moments_and_count():
    state = optim.init_adam(_params())
    assert int(state.count) == 0 and state.count.dtype == jnp.int32
    for tree in (state.mu, state.nu):
        assert jax.tree.structure(tree) == jax.tree.structure(_params())
        assert all(np.all(np.asarray(x) == 0) for x in jax.tree.leaves(tree))


def test_global_norm_is_over_all_leaves():
    tree = {"a": jnp.asarray([3.0, 0.0]), "b": jnp.asarray([[4.0], [12.0]])}
    np.testing.assert_allclose(float(optim.global_norm(tree)), 13.0, rtol=1e-6)


def test_clip_by_global_norm_scales_the_whole_tree_to_max_norm():
    # Global norm 5; each leaf alone is below 5, so a per-leaf clip to 2.5 would give other values.
    grads = {"a": jnp.asarray([3.0]), "b": jnp.asarray([0.0, 4.0])}
    clipped = optim.clip_by_global_norm(grads, 2.5)
    np.testing.assert_allclose(np.asarray(clipped["a"]), [1.5], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(clipped["b"]), [0.0, 2.0], rtol=1e-6)
    np.testing.assert_allclose(float(optim.global_norm(clipped)), 2.5, rtol=1e-6)


def test_clip_by_global_norm_leaves_small_grads_unchanged():
    grads = {"a": jnp.asarray([0.3]), "b": jnp.asarray([-0.4, 0.0])}
    clipped = optim.clip_by_global_norm(grads, 1.0)
    for k in grads:
        np.testing.assert_array_equal(np.asarray(clipped[k]), np.asarray(grads[k]))


def test_clip_by_global_norm_of_zero_grads_is_zero():
    grads = {"a": jnp.zeros((2,)), "b": jnp.zeros((3, 1))}
    clipped = optim.clip_by_global_norm(grads, 1.0)
    assert all(np.all(np.asarray(x) == 0) for x in jax.tree.leaves(clipped))


def test_soft_update_is_polyak_average():
    target = {"w": jnp.asarray([1.0, -2.0]), "b": jnp.asarray([4.0])}
    online = {"w": jnp.asarray([3.0, 2.0]), "b": jnp.asarray([0.0])}
    out = optim.soft_update(target, online, jnp.float32(0.25))
    np.testing.assert_allclose(np.asarray(out["w"]), [1.5, -1.0], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(out["b"]), [3.0], rtol=1e-6)
    for tau, expected in ((0.0, target), (1.0, online)):
        out = optim.soft_update(target, online, jnp.float32(tau))
        for k in expected:
            np.testing.assert_array_equal(np.asarray(out[k]), np.asarray(expected[k]))


def test_periodic_update_copies_exactly_at_multiples_of_period():
    target = {"w": jnp.zeros((2,)), "b": jnp.zeros(())}
    online = {"w": jnp.ones((2,)), "b": jnp.ones(())}
    update = jax.jit(optim.periodic_update, static_argnums=3)  # count traced, as in the agent
    copied = []
    for count in range(11):
        out = update(target, online, jnp.int32(count), 3)
        is_online = all(np.all(np.asarray(out[k]) == np.asarray(online[k])) for k in out)
        is_target = all(np.all(np.asarray(out[k]) == np.asarray(target[k])) for k in out)
        assert is_online != is_target
        copied.append(is_online)
    assert [c for c, was in enumerate(copied) if was] == [0, 3, 6, 9]
