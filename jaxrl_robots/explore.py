"""Exploration: epsilon schedules and epsilon-greedy action choice; Ornstein-Uhlenbeck action noise."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def linear_epsilon(step: jax.Array, start: jax.Array, end: jax.Array, decay_steps: jax.Array) -> jax.Array:
    """Epsilon falling linearly from `start` to `end` over `decay_steps` env steps, then flat."""
    frac = jnp.clip(step.astype(jnp.float32) / jnp.maximum(decay_steps, 1.0), 0.0, 1.0)
    return start + frac * (end - start)


def epsilon_greedy(key: jax.Array, q: jax.Array, epsilon: jax.Array) -> jax.Array:
    """Greedy action with probability 1 - epsilon, else uniform.

    q: (N, A) float32; epsilon: () or (N,). Returns (N,) int32.
    """
    key_explore, key_action = jax.random.split(key)
    n, num_actions = q.shape
    greedy = jnp.argmax(q, axis=-1).astype(jnp.int32)
    random = jax.random.randint(key_action, (n,), 0, num_actions, jnp.int32)
    explore = jax.random.uniform(key_explore, (n,)) < epsilon
    return jnp.where(explore, random, greedy)


def ou_step(noise: jax.Array, key: jax.Array, theta: float, sigma: jax.Array) -> jax.Array:
    """One env step of Ornstein-Uhlenbeck noise, x' = (1 - theta) x + sigma eps, eps ~ N(0, 1).

    The discrete process of Lillicrap et al. (2016) with dt = 1 step; its stationary std is
    sigma / sqrt(theta (2 - theta)) (2.6 sigma at theta = 0.15), and successive values are
    correlated over about 1 / theta steps. noise: (N, action_dim); sigma: () or (N, 1).
    """
    return (1.0 - theta) * noise + sigma * jax.random.normal(key, noise.shape, noise.dtype)
