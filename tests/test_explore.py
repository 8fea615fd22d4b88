"""The spherical paper's sinusoid exploration noise (seeds/002 eqs. 3.1-3.5): the per-episode draws
and their distributions, redraws at episode ends only, the mean and std of the noise against the
formula, the p(n) schedule, and the fraction of noisy episodes."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxrl_robots import explore

NUM_ENVS = 20_000


def test_sinusoid_draws_have_the_papers_distributions():
    state = explore.init_sinusoid(jax.random.key(0), NUM_ENVS, 2)
    for draws in (state.amplitude, state.omega, state.sigma):  # N(0, 1)
        x = np.asarray(draws)
        assert abs(x.mean()) < 0.03 and x.std() == pytest.approx(1.0, abs=0.03)
    phase = np.asarray(state.phase)  # U(-pi, pi), one per action dimension, independent
    assert phase.shape == (NUM_ENVS, 2) and np.all(np.abs(phase) <= np.pi)
    assert abs(phase.mean()) < 0.05 and phase.std() == pytest.approx(np.pi / np.sqrt(3), rel=0.02)
    assert abs(np.corrcoef(phase[:, 0], phase[:, 1])[0, 1]) < 0.03
    # n = 0 at the start of a run, so p = 1: every first episode is noisy.
    assert np.all(np.asarray(state.noisy)) and not np.any(np.asarray(state.steps)) and int(state.episodes) == 0


def test_sinusoid_draws_stay_fixed_within_an_episode_and_change_after_it():
    state = explore.init_sinusoid(jax.random.key(0), 6, 2)
    done = jnp.asarray([False, True, False, True, False, False])
    after = explore.next_sinusoid(state, jax.random.key(1), done, 0.25, 4000)
    ended, going_on = np.asarray(done), ~np.asarray(done)
    for name in ("amplitude", "omega", "sigma", "phase"):
        old, new = np.asarray(getattr(state, name)), np.asarray(getattr(after, name))
        np.testing.assert_array_equal(new[going_on], old[going_on])
        assert np.all(new[ended] != old[ended]), name
    np.testing.assert_array_equal(np.asarray(after.noisy)[going_on], np.asarray(state.noisy)[going_on])
    np.testing.assert_array_equal(np.asarray(after.steps), [1, 0, 1, 0, 1, 1])
    assert int(after.episodes) == 2
    # Another step with no episode ending: the draws stay, the clocks run on.
    later = explore.next_sinusoid(after, jax.random.key(2), jnp.zeros(6, bool), 0.25, 4000)
    np.testing.assert_array_equal(np.asarray(later.phase), np.asarray(after.phase))
    np.testing.assert_array_equal(np.asarray(later.steps), [2, 1, 2, 1, 2, 2])
    assert int(later.episodes) == 2


def test_sinusoid_noise_has_the_mean_and_std_of_eqs_3_1_to_3_4():
    """Every env with the same draws A = 1.5, omega = -2 rad/s, sigma = -0.4 (std |sigma|) and
    phases (0.3, -2.0), 7 steps into the episode at dt = 0.05 s: t = 0.35 s."""
    a, omega, sigma, phases, dt, steps = 1.5, -2.0, -0.4, np.asarray([0.3, -2.0]), 0.05, 7
    full = lambda v: jnp.full((NUM_ENVS,), v, jnp.float32)  # noqa: E731
    state = explore.SinusoidNoise(amplitude=full(a), omega=full(omega), sigma=full(sigma),
                                  phase=jnp.tile(jnp.asarray(phases, jnp.float32), (NUM_ENVS, 1)),
                                  noisy=jnp.ones((NUM_ENVS,), bool), steps=jnp.full((NUM_ENVS,), steps, jnp.int32),
                                  episodes=jnp.zeros((), jnp.int32))
    noise = np.asarray(explore.sinusoid_noise(state, jax.random.key(3), dt))
    mean = a * np.sin(omega * steps * dt + phases)  # (0.32, -1.47)
    np.testing.assert_allclose(noise.mean(0), mean, atol=4 * abs(sigma) / np.sqrt(NUM_ENVS))
    np.testing.assert_allclose(noise.std(0), abs(sigma), rtol=0.02)
    quiet = dataclasses.replace(state, noisy=jnp.zeros((NUM_ENVS,), bool))
    assert not np.any(np.asarray(explore.sinusoid_noise(quiet, jax.random.key(3), dt)))


def test_sinusoid_probability_falls_linearly_to_p_min_then_stays():
    p = lambda n, decay=4000: float(explore.sinusoid_probability(jnp.int32(n), 0.25, decay))  # noqa: E731
    assert [p(0), p(2000), p(4000), p(8000)] == pytest.approx([1.0, 0.625, 0.25, 0.25])
    assert [p(0, 100), p(50, 100), p(100, 100), p(200, 100)] == pytest.approx([1.0, 0.625, 0.25, 0.25])
    # The default decay keeps eq. 3.5's printed slope, -18.75e-5 per episode.
    assert (p(0) - p(1000)) / 1000 == pytest.approx(18.75e-5)


def test_the_fraction_of_noisy_episodes_is_p():
    """All envs end an episode at once after 20 000 earlier ones: n = 40 000 of a decay over 80 000,
    p = 0.625."""
    state = dataclasses.replace(explore.init_sinusoid(jax.random.key(0), NUM_ENVS, 2),
                                episodes=jnp.int32(NUM_ENVS))
    after = explore.next_sinusoid(state, jax.random.key(4), jnp.ones((NUM_ENVS,), bool), 0.25, 80_000)
    assert int(after.episodes) == 2 * NUM_ENVS
    fraction = float(np.mean(np.asarray(after.noisy)))
    assert fraction == pytest.approx(0.625, abs=4 * np.sqrt(0.625 * 0.375 / NUM_ENVS))
