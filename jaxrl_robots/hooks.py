"""The loop's hooks: the optional features a config turns on, set up here in one place, so that
the training loop calls records and names none of them.

    on_init     change the fresh agent state at the start of a run, in order:
                  agent.obs_features   the networks read only the first k features (0 keys)
                  imitation.steps      pre-training on the env's teacher (imitation.py; 1 key)
    on_insert   transform each iteration's N transitions before they enter the replay, in order:
                  replay.n_step        n-step returns from a window of the last n steps (0 keys)
                  replay.hindsight_horizon  also N relabelled copies (hindsight.py; 1 key)
    observe     the observations as the replay stores them (agent.obs_features: the hidden
                features at 0), else as observed
    update_inputs  the agent's extra update inputs from a sampled batch
                  imitation.margin_weight  the teacher's actions, `demo_action` (B,) int32

`make_hooks` checks the env and the agent against what the config asks for (`protocols`) and
refuses a missing method with a one-line `ConfigError`; it also binds the env's action mask into
the agent (dqn.action_mask). A hook that draws keys declares how many (`keys`); the loop draws
them from the run's key as it draws every component's (`loop.draw_keys`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from jaxrl_robots import agents, hindsight, imitation, replay
from jaxrl_robots.config import Config
from jaxrl_robots.protocols import (
    GoalEnv,
    MaskedEnv,
    NoisyAgent,
    QAgent,
    RestrictableAgent,
    TeacherEnv,
    find_env,
    missing,
    offers,
)
from jaxrl_robots.replay import Transition


@dataclasses.dataclass(frozen=True)
class InitHook:
    """apply(agent_state, keys, hparams) -> agent_state, drawing `keys` keys (a tuple of that many)."""

    keys: int
    apply: Callable[[Any, tuple, Any], Any]


@dataclasses.dataclass(frozen=True)
class InsertHook:
    """A per-env state, init(example_batch) with leaves (N, ...), and
    push(state, batch, mask, done, keys, hparams) -> (state, batch, mask): the batch (leaves
    (M, ...)) and its (M,) bool mask of rows to store (None: all) after this hook, from those
    before it and the step's done (N,) bool; `keys` keys drawn (a tuple of that many)."""

    keys: int
    init: Callable[[Transition], Any]
    push: Callable[[Any, Transition, jax.Array | None, jax.Array, tuple, Any],
                   tuple[Any, Transition, jax.Array | None]]


def as_observed(obs: jax.Array, hparams: Any) -> jax.Array:
    del hparams
    return obs


def no_inputs(batch: Transition) -> dict:
    del batch
    return {}


@dataclasses.dataclass(frozen=True)
class Hooks:
    """What the config turns on; see the module docstring. The defaults do nothing."""

    on_init: tuple[InitHook, ...] = ()
    on_insert: tuple[InsertHook, ...] = ()
    observe: Callable[[jax.Array, Any], jax.Array] = as_observed  # (N, obs_dim), hparams -> (N, obs_dim)
    update_inputs: Callable[[Transition], dict] = no_inputs  # batch (leaves (B, ...)) -> {name: (B, ...)}


def obs_features_hooks(agent: Any) -> tuple[InitHook, Callable]:
    """agent.obs_features = k: the networks' first layers restricted to the first k features at
    init, and the replay's observations with the others at 0 (so their weights get no gradient);
    k is the hparams' obs_features, traced (a sweep may vary it in one program)."""

    def visible(hparams: Any) -> jax.Array:
        return agents.visible_features(hparams.obs_features, agent.obs_dim)

    def restrict(agent_state: Any, keys: tuple, hparams: Any) -> Any:
        del keys
        return agent.restrict_obs(agent_state, visible(hparams))

    return InitHook(keys=0, apply=restrict), lambda obs, hparams: agents.mask_obs(obs, visible(hparams))


def imitation_hook(env: Any, agent: Any, cfg: Config) -> InitHook:
    """imitation.steps > 0: `imitation.pretrain` on the env's teacher, from the hook's one key."""
    teacher = imitation.teacher_of(env)

    def pretrain(agent_state: Any, keys: tuple, hparams: Any) -> Any:
        del hparams
        agent_state, _ = imitation.pretrain(env, teacher, agent, agent_state, keys[0], cfg.imitation,
                                            cfg.train.num_envs)
        return agent_state

    return InitHook(keys=1, apply=pretrain)


def nstep_hook(n: int) -> InsertHook:
    """replay.n_step = n > 1: n-step transitions (`replay.push_nstep`), none in the first n - 1 iterations."""

    def push(window, batch, mask, done, keys, hparams):
        del mask, keys
        return replay.push_nstep(window, batch, done, hparams.gamma)

    return InsertHook(keys=0, init=lambda example: replay.init_nstep(example, n), push=push)


def hindsight_hook(env: Any, horizon: int) -> InsertHook:
    """replay.hindsight_horizon = H > 0: beside the N transitions, N relabelled ones from H steps
    ago (`hindsight.push`, from the hook's one key), 2N rows in all."""
    hooks = hindsight.hindsight_of(env)

    def push(goals, batch, mask, done, keys, hparams):
        del done, hparams
        goals, relabelled, valid = hindsight.push(goals, batch, keys[0], hooks)
        batch = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), batch, relabelled)
        return goals, batch, jnp.concatenate([jnp.ones_like(valid) if mask is None else mask, valid])

    return InsertHook(keys=1, init=lambda example: hindsight.init_window(example, horizon), push=push)


def margin_inputs(env: Any) -> Callable[[Transition], dict]:
    """imitation.margin_weight > 0: the teacher's actions on the batch's obs_tm1, for DQN's large-margin loss."""
    teacher = imitation.teacher_of(env)
    return lambda batch: {"demo_action": teacher(batch.obs_tm1).astype(jnp.int32)}


def action_mask_asked(cfg: Config) -> bool:
    """dqn.action_mask, read here only."""
    return cfg.dqn.action_mask


def shown(value: Any) -> str:
    """A config value as TOML writes it: true, "ou", 10, 1.0."""
    return "true" if value is True else f'"{value}"' if isinstance(value, str) else str(value)


def check(env: Any, agent: Any, cfg: Config) -> None:
    """A one-line `ConfigError` for the first feature the config asks for that the env or the
    agent lacks: (setting, its value, the value that turns it off, the protocol it needs)."""
    noise = cfg.explore.noise if cfg.explore.noise in ("ou", "sinusoid") and cfg.agent.algo != "dqn" else ""
    of_env = [
        ("imitation.steps", cfg.imitation.steps, "0", TeacherEnv),
        ("imitation.margin_weight", cfg.imitation.margin_weight, "0", TeacherEnv),
        ("replay.hindsight_horizon", cfg.replay.hindsight_horizon, "0", GoalEnv),
        ("dqn.action_mask", action_mask_asked(cfg), "false", MaskedEnv),
    ]
    of_agent = [
        ("agent.obs_features", cfg.agent.obs_features, "0", RestrictableAgent),
        ("imitation.steps", cfg.imitation.steps, "0", QAgent),
        ("explore.noise", noise, '"gaussian"', NoisyAgent),
    ]
    for setting, value, off, protocol in of_env:
        if value and find_env(env, protocol) is None:
            raise missing(setting, shown(value), off, f"env {cfg.env.name!r}", protocol)
    for setting, value, off, protocol in of_agent:
        if value and not offers(agent, protocol):
            raise missing(setting, shown(value), off, f"agent {cfg.agent.algo!r}", protocol)


def make_hooks(env: Any, agent: Any, cfg: Config) -> tuple[Any, Hooks]:
    """The agent (with the env's action mask bound where dqn.action_mask is set) and the hooks
    of `cfg` for `env` (an `AutoReset`); `check` first."""
    check(env, agent, cfg)
    if action_mask_asked(cfg):
        agent = dataclasses.replace(agent, action_mask=find_env(env, MaskedEnv).action_mask)
    on_init, on_insert, observe, update_inputs = [], [], as_observed, no_inputs
    if cfg.agent.obs_features > 0:
        restrict, observe = obs_features_hooks(agent)
        on_init.append(restrict)
    if cfg.imitation.steps > 0:
        on_init.append(imitation_hook(env, agent, cfg))
    if cfg.replay.n_step > 1:
        on_insert.append(nstep_hook(cfg.replay.n_step))
    if cfg.replay.hindsight_horizon > 0:
        on_insert.append(hindsight_hook(env, cfg.replay.hindsight_horizon))
    if cfg.imitation.margin_weight > 0:
        update_inputs = margin_inputs(env)
    return agent, Hooks(on_init=tuple(on_init), on_insert=tuple(on_insert), observe=observe,
                        update_inputs=update_inputs)
