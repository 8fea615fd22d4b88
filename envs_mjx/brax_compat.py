"""Interop with brax (0.14): our envs as brax envs (`to_brax`), brax's envs as ours (`from_brax`).

The one module of `envs_mjx` that imports brax; `envs_mjx.make("brax:NAME")` imports it on first
use, so `import envs_mjx` never does.

Ours -> brax (`to_brax(env)`, for brax's trainers `brax.training.agents.sac.train` / `ppo.train`):

    pipeline_state    our whole `State` (physics, info, step counter, key), so brax's
                      `AutoResetWrapper`, which restores the first `pipeline_state` and `obs` of
                      each env when `done`, resets all of it
    obs, reward       ours, float32
    done              () float32, our `terminated` (with `time_limit=True`: or `truncated`)
    metrics           ours (`success`, ...); brax's `EpisodeWrapper` sums them per episode
    info              {"truncation": () float32}, our `truncated and not terminated` with
                      `time_limit=True`, else 0; wrappers outside add their own keys
    action            (d,) float32 in [-1, 1], brax's convention (its policies squash with tanh),
                      mapped linearly onto our `Box(low, high)`; `Discrete` envs are refused

Which time limit rules. Every brax trainer wraps the env in brax's `EpisodeWrapper`, which counts
steps itself, sets `done` at `episode_length` and overwrites `info["truncation"]` with
`(steps >= episode_length) * (1 - inner done)`: an inner `done` raised by our own time limit
would be read as a termination (no bootstrap). So by default (`time_limit=False`) the env, like
every brax env, reports only `terminated`, and **brax's `episode_length` rules**; pass
`episode_length=env.spec.max_steps` for the task as we define it. Our env keeps stepping past its
own `max_steps` if `episode_length` is longer (its `truncated` is then ignored). With
`time_limit=True` the env reports its own limit as `EpisodeWrapper` would (`done` = 1,
`info["truncation"]` = 1), for stepping it without brax's wrappers; stepped under
`EpisodeWrapper` it raises, since that pairing mislabels truncations. Training with brax:

    with brax_compat.jax_compat_for_brax_trainers():  # brax 0.14.2 on jax 0.10, see there
        make_policy, params, metrics = sac.train(to_brax(env), num_timesteps=...,
                                                 episode_length=env.spec.max_steps, ...)
    policy = make_policy(params, deterministic=True)  # obs -> (action in [-1, 1], extras)

Brax -> ours (`from_brax(env_or_name, max_steps)`, e.g. `make("brax:inverted_pendulum")`):

    Observation       brax's `obs`, (observation_size,) float32
    Action            Box, (action_size,) in [-1, 1] (brax's envs scale to their actuator range)
    Reward            brax's `reward`, float32
    terminated        brax's `done` (brax's bare envs have no time limit)
    truncated         our step counter (`BraxInfo.steps`) reached `max_steps`
    physics           the whole brax `State` (brax's `info`, e.g. its per-env PRNG, included)
    metrics           {"success": survived to the time limit} for the balancing tasks
                      (`inverted_pendulum`, `inverted_double_pendulum`), whose termination is a
                      fall; none for the others (brax's own metrics stay in `physics.metrics`)

Here our `AutoReset` draws a fresh start state per episode; brax's `AutoResetWrapper` (under
`to_brax`) restarts every env from its first state, so N envs see N start states in a whole run.
brax's envs take raw `uint32` keys; `from_brax` passes `jax.random.key_data` of a typed key.
Run brax's envs jitted: op by op, one reset of brax's pipeline takes seconds.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
from collections.abc import Iterator
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from brax import envs as brax_envs
from brax.envs import inverted_double_pendulum, inverted_pendulum
from brax.envs.wrappers import training as brax_training

from envs_mjx import BRAX_PREFIX, UnknownEnvError
from envs_mjx.core import Array, AutoReset, Box, Discrete, EnvSpec, Key, State, pytree_dataclass, start_state

# Brax envs whose termination is a fall, so surviving to the time limit is the task's success.
_BALANCING = (inverted_pendulum.InvertedPendulum, inverted_double_pendulum.InvertedDoublePendulum)

# Brax's training wrappers: `from_brax` takes a bare env, since our `AutoReset` and `max_steps`
# take their place.
_BRAX_TRAINING_WRAPPERS = (brax_training.EpisodeWrapper, brax_training.AutoResetWrapper,
                           brax_training.VmapWrapper, brax_training.EvalWrapper)


# ---- ours as brax -----------------------------------------------------------------------------


class ToBrax(brax_envs.Env):
    """An env of ours behind brax's `Env` interface; build with `to_brax`. Per-example."""

    def __init__(self, env: Any, time_limit: bool):
        if isinstance(env, AutoReset):
            raise ValueError("to_brax: pass the bare env, not AutoReset(env); brax's trainers reset it with their "
                             "own AutoResetWrapper")
        if isinstance(env.spec.action, Discrete):
            raise ValueError(
                f"to_brax: {type(env).__name__} has Discrete({env.spec.action.n}) actions; brax's trainers "
                f"(SAC, PPO) act in a continuous box [-1, 1]^d, so only Box action spaces convert")
        if len(env.spec.obs_shape) != 1:
            raise ValueError(f"to_brax: observation shape {env.spec.obs_shape} is not flat; brax's trainers "
                             f"take (observation_size,) observations")
        self.env = env
        self.time_limit = time_limit

    @property
    def observation_size(self) -> int:
        return self.env.spec.obs_shape[0]

    @property
    def action_size(self) -> int:
        return len(self.env.spec.action.low)

    @property
    def backend(self) -> str:
        return "jaxrl_robots"

    def _env_action(self, action: Array) -> Array:
        """brax's (d,) action in [-1, 1] as ours in [low, high], affinely; the env clips as it does."""
        low = jnp.asarray(self.env.spec.action.low, jnp.float32)
        high = jnp.asarray(self.env.spec.action.high, jnp.float32)
        return low + (jnp.asarray(action, jnp.float32) + 1.0) * 0.5 * (high - low)

    def reset(self, rng: Key) -> brax_envs.State:
        """brax's reset: our reset under `rng` (raw uint32 (2,) as brax passes, or typed)."""
        state = self.env.reset(rng)
        zero = jnp.zeros((), jnp.float32)
        # No `steps` in info: brax's EpisodeWrapper adds its own count to the inner env's
        # info["steps"], so a second counter there would be summed into it.
        return brax_envs.State(pipeline_state=state, obs=state.obs, reward=zero, done=zero,
                               metrics=dict(state.metrics), info={"truncation": zero})

    def step(self, state: brax_envs.State, action: Array) -> brax_envs.State:
        """brax's step: our step under the rescaled action; `done` and `truncation` as above.

        `metrics` and `info` keep the keys that wrappers outside added (brax's EvalWrapper puts
        `reward` in `metrics`, its EpisodeWrapper `steps` in `info`), as brax's own envs do."""
        if self.time_limit and "episode_done" in state.info:  # a key brax's EpisodeWrapper adds
            raise ValueError(
                "to_brax(env, time_limit=True) stepped under brax's EpisodeWrapper (as brax's trainers wrap "
                "envs): that wrapper would read our time limit as a termination. Pass to_brax(env) and "
                "episode_length=env.spec.max_steps to the trainer; brax's episode_length then rules")
        stepped = self.env.step(state.pipeline_state, self._env_action(action))
        if self.time_limit:
            done = stepped.terminated | stepped.truncated
            truncation = stepped.truncated & ~stepped.terminated
        else:
            done = stepped.terminated
            truncation = jnp.zeros((), bool)
        return state.replace(pipeline_state=stepped, obs=stepped.obs, reward=stepped.reward.astype(jnp.float32),
                             done=done.astype(jnp.float32), metrics={**state.metrics, **stepped.metrics},
                             info={**state.info, "truncation": truncation.astype(jnp.float32)})


def _device_put_replicated(tree: Any, devices: Any) -> Any:
    """jax's removed `device_put_replicated`: each leaf stacked along a new leading axis, one copy
    per device, laid over a 1-D mesh of `devices` (what brax's `_unpmap` reads back)."""
    devices = tuple(devices)
    mesh = jax.sharding.Mesh(np.asarray(devices), ("devices",))
    sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("devices"))
    return jax.tree.map(lambda x: jax.device_put(jnp.stack([jnp.asarray(x)] * len(devices)), sharding), tree)


@contextlib.contextmanager
def jax_compat_for_brax_trainers() -> Iterator[None]:
    """Inside this block `jax.device_put_replicated` exists again, for brax's trainers.

    brax 0.14.2's `sac.train` and `ppo.train` call it, and jax 0.10 removed it (AttributeError
    "jax.device_put_replicated is deprecated"; google/brax#671). Where jax still has it, this
    does nothing.
    """
    if hasattr(jax, "device_put_replicated"):
        yield
        return
    jax.device_put_replicated = _device_put_replicated
    try:
        yield
    finally:
        del jax.device_put_replicated


def to_brax(env: Any, time_limit: bool = False) -> ToBrax:
    """An env of ours (Box actions) as a `brax.envs.Env`, for brax's trainers; see the module docstring.

    time_limit: False (for brax's trainers): `done` is `terminated` only and brax's
        `episode_length` is the time limit; True: also report our `max_steps` as `done` with
        `info["truncation"]` = 1, for stepping without brax's `EpisodeWrapper`.
    Raises ValueError for a Discrete action space, a non-flat observation or an AutoReset-wrapped env.
    """
    return ToBrax(env, time_limit)


# ---- brax as ours -----------------------------------------------------------------------------


@pytree_dataclass
class BraxInfo:
    steps: Array  # () int32, steps taken in this episode


def _raw_key(key: Key) -> Array:
    """brax's key convention, raw uint32 data, from a typed or raw key."""
    return jax.random.key_data(key) if jnp.issubdtype(key.dtype, jax.dtypes.prng_key) else key


@dataclasses.dataclass(frozen=True)
class FromBrax:
    """A bare brax env as an env of ours; build with `from_brax`. See the module docstring."""

    brax_env: Any  # brax.envs.Env without brax's episode / auto-reset / vmap wrappers
    max_steps: int = 1000  # time limit, steps (truncated)

    @functools.cached_property
    def spec(self) -> EnvSpec:
        # Shapes only: brax's `observation_size` would run a reset.
        obs = jax.eval_shape(self.brax_env.reset, jax.random.PRNGKey(0)).obs
        if not hasattr(obs, "shape") or len(obs.shape) != 1:
            raise ValueError(f"from_brax: {type(self.brax_env).__name__}'s observation is not a flat array ({obs})")
        d = self.brax_env.action_size
        return EnvSpec(obs_shape=tuple(obs.shape), action=Box(low=(-1.0,) * d, high=(1.0,) * d),
                       max_steps=self.max_steps)

    @property
    def _balancing(self) -> bool:
        return isinstance(self.brax_env.unwrapped, _BALANCING)

    def _metrics(self, survived: Array) -> dict:
        return {"success": survived.astype(jnp.float32)} if self._balancing else {}

    def _our_brax_state(self, brax_state: brax_envs.State) -> brax_envs.State:
        # Some brax envs return Python floats (inverted_pendulum's reward of 1.0); fix dtypes so the
        # state is the same pytree type after a reset and after a step (scan carries, AutoReset).
        return brax_state.replace(reward=jnp.asarray(brax_state.reward, jnp.float32),
                                  done=jnp.asarray(brax_state.done, jnp.float32))

    def reset(self, key: Key) -> State:
        """brax's reset under a key drawn from `key`. Per-example."""
        key_brax, key_next = jax.random.split(key)
        brax_state = self._our_brax_state(self.brax_env.reset(_raw_key(key_brax)))
        return start_state(brax_state.obs.astype(jnp.float32), brax_state,
                           BraxInfo(steps=jnp.zeros((), jnp.int32)), self._metrics(jnp.zeros((), bool)), key_next)

    def step(self, state: State, action: Array) -> State:
        """brax's step. action: (action_size,) float32 in [-1, 1]. Per-example."""
        brax_state = self._our_brax_state(self.brax_env.step(state.physics, jnp.asarray(action, jnp.float32)))
        steps = state.info.steps + 1
        terminated = brax_state.done > 0
        truncated = steps >= self.max_steps
        obs = brax_state.obs.astype(jnp.float32)
        return dataclasses.replace(
            state, obs=obs, reward=brax_state.reward, terminated=terminated, truncated=truncated, final_obs=obs,
            physics=brax_state, info=BraxInfo(steps=steps), metrics=self._metrics(truncated & ~terminated),
        )


def brax_env_names() -> tuple[str, ...]:
    """The names `brax.envs.get_environment` knows (brax's own and those registered since)."""
    # brax keeps its registry private (`brax.envs._envs`) and offers no listing.
    return tuple(sorted(getattr(brax_envs, "_envs", {})))


def get_brax_env(name: str, **settings: Any) -> brax_envs.Env:
    """`brax.envs.get_environment(name, **settings)`, with UnknownEnvError for a bad name or setting."""
    if name not in brax_env_names():
        raise UnknownEnvError(f"env.name = {BRAX_PREFIX + name!r}: brax has no env {name!r}; brax's envs are "
                              f"{', '.join(BRAX_PREFIX + n for n in brax_env_names())}")
    try:
        return brax_envs.get_environment(name, **settings)
    except TypeError as err:  # an unknown keyword of the env's constructor
        raise UnknownEnvError(f"env.params of {BRAX_PREFIX}{name}: {err}") from None


def from_brax(brax_env_or_name: Any, max_steps: int = 1000) -> FromBrax:
    """A brax env (a bare `brax.envs.Env`, or a name of brax's registry) as an env of ours.

    max_steps: our time limit, steps (1000: brax's default `episode_length`).
    Raises UnknownEnvError for an unknown name, ValueError for an env in brax's training wrappers.
    """
    brax_env = get_brax_env(brax_env_or_name) if isinstance(brax_env_or_name, str) else brax_env_or_name
    layer = brax_env
    while isinstance(layer, brax_envs.Wrapper):
        if isinstance(layer, _BRAX_TRAINING_WRAPPERS):
            raise ValueError(f"from_brax: the env is wrapped in brax's {type(layer).__name__}; pass the bare env "
                             f"(brax.envs.get_environment), our AutoReset and max_steps take those wrappers' place")
        layer = layer.env
    if not isinstance(max_steps, int) or isinstance(max_steps, bool) or max_steps < 1:
        raise ValueError(f"from_brax: max_steps = {max_steps!r}: must be an integer >= 1")
    return FromBrax(brax_env=brax_env, max_steps=max_steps)


def make(name: str, **settings: Any) -> FromBrax:
    """The registry's "brax:NAME": brax's env NAME with `settings` for its constructor (backend,
    n_frames, reward weights, ...), except `max_steps`, our time limit (default 1000)."""
    max_steps = settings.pop("max_steps", 1000)
    return from_brax(get_brax_env(name, **settings), max_steps=max_steps)
