"""Adam with bias correction and optional global-norm clipping; soft and hard target updates."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs_mjx.core import pytree_dataclass
from jaxrl_robots.nets import Params


@pytree_dataclass
class AdamState:
    count: jax.Array  # () int32, updates applied so far
    mu: Params  # first-moment estimate, same tree as the params
    nu: Params  # second-moment estimate, same tree as the params


def init_adam(params: Params) -> AdamState:
    zeros = jax.tree.map(jnp.zeros_like, params)
    return AdamState(count=jnp.zeros((), jnp.int32), mu=zeros, nu=jax.tree.map(jnp.zeros_like, params))


def global_norm(tree: Params) -> jax.Array:
    """sqrt of the sum of squares of every leaf: () float32."""
    return jnp.sqrt(sum(jnp.sum(jnp.square(x)) for x in jax.tree.leaves(tree)))


def clip_by_global_norm(grads: Params, max_norm: float) -> Params:
    """Scale `grads` so that their global norm is at most `max_norm`."""
    norm = global_norm(grads)
    factor = jnp.minimum(1.0, max_norm / jnp.maximum(norm, 1e-12))
    return jax.tree.map(lambda g: g * factor, grads)


def adam_update(
    grads: Params,
    state: AdamState,
    params: Params,
    lr: jax.Array,
    b1: float = 0.9,
    b2: float = 0.999,
    eps: float = 1e-8,
    max_grad_norm: float | None = None,
) -> tuple[Params, AdamState]:
    """One Adam step (Kingma and Ba, Algorithm 1). `lr` may be traced (a swept hyper-parameter)."""
    if max_grad_norm is not None:
        grads = clip_by_global_norm(grads, max_grad_norm)
    count = state.count + 1
    mu = jax.tree.map(lambda m, g: b1 * m + (1.0 - b1) * g, state.mu, grads)
    nu = jax.tree.map(lambda v, g: b2 * v + (1.0 - b2) * jnp.square(g), state.nu, grads)
    t = count.astype(jnp.float32)
    mu_scale = 1.0 / (1.0 - b1**t)
    nu_scale = 1.0 / (1.0 - b2**t)
    new_params = jax.tree.map(
        lambda p, m, v: p - lr * (m * mu_scale) / (jnp.sqrt(v * nu_scale) + eps), params, mu, nu
    )
    return new_params, AdamState(count=count, mu=mu, nu=nu)


def soft_update(target: Params, online: Params, tau: jax.Array) -> Params:
    """Polyak averaging: target <- (1 - tau) target + tau online."""
    return jax.tree.map(lambda t, o: (1.0 - tau) * t + tau * o, target, online)


def periodic_update(target: Params, online: Params, count: jax.Array, period: int) -> Params:
    """Hard copy of `online` into `target` when `count` is a multiple of `period`."""
    copy = (count % period) == 0
    return jax.tree.map(lambda t, o: jnp.where(copy, o, t), target, online)
