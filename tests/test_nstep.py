"""n-step returns from the rolling window against a plain Python loop."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxrl_robots.replay import Transition, init_nstep, push_nstep


def _reference(r, term, trunc, start, n, gamma):
    """Return, bootstrap step and bootstrap discount of the n-step transition starting at `start`."""
    ret, k = 0.0, start
    while True:
        ret += gamma ** (k - start) * r[k]
        if term[k] or trunc[k] or k == start + n - 1:
            break
        k += 1
    return ret, k, gamma ** (k - start) * (0.0 if term[k] else 1.0)


@pytest.mark.parametrize("n", [1, 2, 5])
def test_nstep_window_matches_python_loop_across_episode_ends(n):
    rng = np.random.default_rng(n)
    steps, num_envs, gamma = 60, 3, 0.9
    r = rng.normal(size=(steps, num_envs)).astype(np.float32)
    term = rng.random((steps, num_envs)) < 0.15
    trunc = (rng.random((steps, num_envs)) < 0.15) & ~term
    assert term.any() and trunc.any()
    obs = np.arange(steps * num_envs, dtype=np.float32).reshape(steps, num_envs, 1)
    zeros = jnp.zeros((num_envs,))
    window = init_nstep(Transition(zeros[:, None], zeros.astype(jnp.int32), zeros, zeros[:, None], zeros), n)
    for t in range(steps):
        batch = Transition(
            obs_tm1=jnp.asarray(obs[t]),
            action=jnp.full((num_envs,), t, jnp.int32),
            reward_t=jnp.asarray(r[t]),
            obs_t=jnp.asarray(obs[t] + 0.5),  # the step's final observation
            discount_t=jnp.asarray(1.0 - term[t], jnp.float32),
        )
        window, out, valid = push_nstep(window, batch, jnp.asarray(term[t] | trunc[t]), jnp.float32(gamma))
        start = t - n + 1
        np.testing.assert_array_equal(np.asarray(valid), start >= 0)
        if start < 0:
            continue
        for e in range(num_envs):
            ret, k, discount = _reference(r[:, e], term[:, e], trunc[:, e], start, n, gamma)
            assert int(out.action[e]) == start
            np.testing.assert_allclose(float(out.reward_t[e]), ret, rtol=0, atol=1e-5)
            assert float(out.obs_t[e, 0]) == obs[k, e, 0] + 0.5
            np.testing.assert_allclose(float(out.discount_t[e]), discount, rtol=0, atol=1e-6)
