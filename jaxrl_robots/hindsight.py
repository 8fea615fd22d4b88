"""Hindsight goal relabelling (Andrychowicz et al. 2017, "Hindsight Experience Replay", the
"future" strategy), for goal-reaching envs whose observation holds the goal.

Each transition is stored twice: as it happened, and once more with its goal replaced by a place
that its env actually reached within the next `horizon` steps (uniform over those steps, the
transition's own next state included), with the reward and termination that goal would have
given. The relabelled copies turn a sparse success reward into a stream of successes at the goals
the exploring policy does reach.

The env offers two pure functions, `protocols.GoalEnv` (looked up through wrappers' `.env`):

    achieved_goal(obs)  (..., obs_dim) -> (..., goal_dim): the goal an observation has reached
    relabel(batch, goal)  Transition (leaves (N, ...)), goal (N, goal_dim) -> the Transition as if
                          its goal had been `goal`: observations, reward_t and discount_t

The goals come from a window of the last `horizon` steps of each env, so a relabelled copy enters
the replay `horizon - 1` iterations after the original. The window ignores episode ends: a goal is
a place, and any reached place is a valid goal for the transition (envs that restart elsewhere
just give a far goal). This suits envs like `panda_reach`, whose pose carries over between
episodes; the relabelled copy keeps the original's failure rewards (a workspace violation, a
timeout), which do not depend on the goal.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from envs_mjx.core import pytree_dataclass
from jaxrl_robots.protocols import GoalEnv, find_env
from jaxrl_robots.replay import Transition


@dataclasses.dataclass(frozen=True)
class Hindsight:
    """The env's relabelling hooks; see the module docstring."""

    achieved_goal: Callable[[jax.Array], jax.Array]
    relabel: Callable[[Transition, jax.Array], Transition]


def hindsight_of(env: Any) -> Hindsight | None:
    """The env's hooks (`achieved_goal` and `relabel`), looking through wrappers' `.env`; None if none."""
    goal_env = find_env(env, GoalEnv)
    return None if goal_env is None else Hindsight(achieved_goal=goal_env.achieved_goal, relabel=goal_env.relabel)


@pytree_dataclass
class GoalWindow:
    """The last `horizon` one-step transitions of each of N envs, a ring: leaves (horizon, N, ...), the
    step pushed k-th in slot k % horizon; `pushed` () int32 counts steps pushed, so the first
    horizon - 1 iterations relabel nothing. (A ring, not a shifted array: a shift would copy the
    whole window every step.)"""

    steps: Transition
    pushed: jax.Array


def init_window(example_batch: Transition, horizon: int) -> GoalWindow:
    """An empty window for batches shaped like `example_batch` (leaves (N, ...))."""
    steps = jax.tree.map(lambda x: jnp.zeros((horizon,) + x.shape, x.dtype), example_batch)
    return GoalWindow(steps=steps, pushed=jnp.zeros((), jnp.int32))


def push(window: GoalWindow, batch: Transition, key: jax.Array,
         hooks: Hindsight) -> tuple[GoalWindow, Transition, jax.Array]:
    """Push one batch (leaves (N, ...)); return the window, the window's oldest transitions relabelled
    with a goal reached at one of the `horizon` steps from theirs (uniform per env), and a (N,) bool
    mask of which are valid (all once `horizon` steps have been pushed)."""
    horizon = window.steps.reward_t.shape[0]
    slot = window.pushed % horizon
    steps = jax.tree.map(lambda w, x: w.at[slot].set(x), window.steps, batch)
    oldest = (slot + 1) % horizon  # once full; the slot after the newest
    num_envs = batch.reward_t.shape[0]
    later = jax.random.randint(key, (num_envs,), 0, horizon)  # steps after the oldest whose next state is the goal
    goal = hooks.achieved_goal(steps.obs_t[(oldest + later) % horizon, jnp.arange(num_envs)])  # (N, goal_dim)
    relabelled = hooks.relabel(jax.tree.map(lambda x: x[oldest], steps), goal)
    pushed = window.pushed + 1
    valid = jnp.broadcast_to(pushed >= horizon, (num_envs,))
    return GoalWindow(steps=steps, pushed=pushed), relabelled, valid
