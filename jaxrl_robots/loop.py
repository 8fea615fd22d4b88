"""The generic off-policy training step and `make_train(env, agent, cfg)`.

One iteration, for all N envs at once: act (policy + exploration), step the envs, insert the N
transitions, and every `train_every` iterations run `updates_per_train` gradient updates. A chunk
is a `lax.scan` of iterations followed by a greedy evaluation; the host touches the program only
between chunks. Nothing here knows which robot it trains, nor which replay, exploration or
optional feature the config chose: `make_train` picks them once, as records of pure functions
(`replay.make_replay`, `explore.make_exploration`, `hooks.make_hooks`), and the loop calls those.

Keys: every component declares how many PRNG keys it draws (exploration `init_keys` and
`keys_per_step`, each hook `keys`), and the loop draws them from the run's key by one rule,
`draw_keys`: a split into 1 + count keys, the first carried on, none when the count is 0. At init
the run's key is the third of split(key, 3) (agent, envs, run); the init hooks draw from it in
their order, then the exploration's init. Each iteration the exploration draws first, then the
insert hooks in their order, then each gradient update its sample and update keys; a chunk's
evaluation draws one.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from envs_mjx.core import AutoReset, Env, pytree_dataclass, step_batch
from jaxrl_robots.config import Config, ConfigError, at_least_in_run
from jaxrl_robots.evaluate import make_evaluate
from jaxrl_robots.explore import Exploration, make_exploration
from jaxrl_robots.hooks import Hooks, action_mask_asked, make_hooks
from jaxrl_robots.protocols import Agent
from jaxrl_robots.replay import Replay, Transition, make_replay


@pytree_dataclass
class TrainState:
    agent: Any  # the agent's state (params, target params, optimiser state)
    replay: Any  # the buffer pytree of the config's replay kind
    env_state: Any  # envs_mjx.core.State with leaves (N, ...)
    key: jax.Array  # PRNG key of the run
    iteration: jax.Array  # () int32, iterations done (each N env steps)
    noise: Any = None  # the exploration's per-env state (OU: (N, d) float32; sinusoid: explore.SinusoidNoise)
    inserts: tuple = ()  # each insert hook's state (leaves (..., N, ...)), in the hooks' order
    episode_window: Any = None  # EpisodeWindow: the outcomes of the last train.train_window training episodes


def draw_keys(key: jax.Array, count: int, width: int | None = None) -> tuple[jax.Array, tuple]:
    """The run's key moved on and `count` keys drawn from it: key, *drawn = split(key, 1 + count),
    and no split at all when count = 0. `drawn` is padded with None to `width` entries."""
    drawn = ()
    if count > 0:
        key, *drawn = jax.random.split(key, 1 + count)
    return key, (*drawn, *(None,) * ((width or count) - count))


@pytree_dataclass
class EpisodeWindow:
    """The outcomes of the last K training episodes (all envs), a ring buffer: the training-window
    success of seeds/000 Fig. 2 ("a batch of one hundred episodes ... during the training phase")."""

    success: jax.Array  # (K,) float32, 1 for a success; run episode e (0-based) sits in slot e % K
    episodes: jax.Array  # () int32, training episodes ended so far in the run


def init_episode_window(size: int) -> EpisodeWindow:
    """An empty window of `size` (K) episodes."""
    return EpisodeWindow(success=jnp.zeros((size,), jnp.float32), episodes=jnp.zeros((), jnp.int32))


def push_episodes(window: EpisodeWindow, done: jax.Array, success: jax.Array) -> EpisodeWindow:
    """Add one iteration's ended episodes, done (N,) bool with success (N,) bool, in env order
    (env 0's first), so the window is the same however the envs are laid out."""
    size = window.success.shape[0]
    ended = done.astype(jnp.int32)
    count = jnp.sum(ended)
    rank = jnp.cumsum(ended) - 1  # order among this iteration's ended episodes
    # Only the last K of an iteration survive; dropping the rest keeps the written slots distinct.
    keep = done & (rank >= count - size)
    slot = jnp.where(keep, (window.episodes + rank) % size, size)
    return EpisodeWindow(success=window.success.at[slot].set(success.astype(jnp.float32), mode="drop"),
                         episodes=window.episodes + count)


def window_success(window: EpisodeWindow) -> jax.Array:
    """() float32: the share of the last K training episodes that succeeded (of those so far, before K)."""
    filled = jnp.minimum(window.episodes, window.success.shape[0])
    return jnp.sum(window.success) / jnp.maximum(filled, 1).astype(jnp.float32)


def window_full(window: EpisodeWindow) -> jax.Array:
    """() bool: K episodes have ended, so the window is the paper's full batch."""
    return window.episodes >= window.success.shape[0]


def window_statistics(window: dict, first_iteration: jax.Array, num_envs: int, threshold: float) -> dict:
    """A chunk's training-window statistics from its per-iteration values (`Trainer.train_step`'s
    "window": success (T,) float32, full (T,) bool, episodes (T,) int32) and the run's iteration
    count before the chunk (() int32): the window at the chunk's end, its peak over full windows (-1
    if none was full), and the run's episodes and env steps after the first iteration whose full
    window reached `threshold` (-1 if none did, or threshold = 0, off); all () float32."""
    peak = jnp.max(jnp.where(window["full"], window["success"], -1.0))
    crossed = window["full"] & at_least_in_run(window["success"], threshold) & (threshold > 0)
    first = jnp.argmax(crossed)
    any_crossed = jnp.any(crossed)
    env_steps = ((first_iteration + first + 1) * num_envs).astype(jnp.float32)
    return {
        "window_success": window["success"][-1],
        "window_peak": peak,
        "window_reached_episodes": jnp.where(any_crossed, window["episodes"][first].astype(jnp.float32), -1.0),
        "window_reached_env_steps": jnp.where(any_crossed, env_steps, -1.0),
    }


# Per-iteration sums, accumulated over a chunk.
STEP_METRICS = ("episodes", "successes", "return_sum", "length_sum", "updates", "loss_sum")


@dataclasses.dataclass(frozen=True)
class Trainer:
    """The compiled pieces of a run; build with `make_train`. All methods are pure (jit at the top)."""

    env: AutoReset
    agent: Agent
    cfg: Config
    # Chosen by `make_train` from the three above, so they stay out of equality and hashing: equal
    # trainers are one program to jit's cache, as bound methods `jax.jit(trainer.train)`.
    replay: Replay = dataclasses.field(compare=False)
    exploration: Exploration = dataclasses.field(compare=False)
    hooks: Hooks = dataclasses.field(compare=False)
    # The in-run greedy check's env (`env.check_params`; None: the training env). It is part of the
    # program, so it stays in equality.
    check_env: AutoReset | None = None

    # ---- initial state -------------------------------------------------------------------
    def init(self, key: jax.Array, hparams: Any) -> TrainState:
        num_envs = self.cfg.train.num_envs
        key_agent, key_env, key = jax.random.split(key, 3)
        env_state = jax.vmap(self.env.reset)(jax.random.split(key_env, num_envs))
        agent_state = self.agent.init(key_agent)
        for hook in self.hooks.on_init:
            key, keys = draw_keys(key, hook.keys)
            agent_state = hook.apply(agent_state, keys, hparams)
        example = Transition(
            obs_tm1=env_state.obs[0],
            action=jnp.zeros_like(self.agent.greedy(agent_state, env_state.obs[:1])[0]),  # int32 or (d,) float32
            reward_t=jnp.zeros((), jnp.float32),
            obs_t=env_state.obs[0],
            discount_t=jnp.zeros((), jnp.float32),
        )
        example_batch = jax.tree.map(lambda x: jnp.zeros((num_envs,) + x.shape, x.dtype), example)
        key, (key_noise,) = draw_keys(key, self.exploration.init_keys, 1)
        return TrainState(agent=agent_state, replay=self.replay.init(example), env_state=env_state, key=key,
                          iteration=jnp.zeros((), jnp.int32),
                          noise=self.exploration.init(key_noise, num_envs, example.action.shape),
                          inserts=tuple(hook.init(example_batch) for hook in self.hooks.on_insert),
                          episode_window=init_episode_window(self.cfg.train.train_window))

    # ---- one iteration -------------------------------------------------------------------
    def env_steps(self, state: TrainState) -> jax.Array:
        return state.iteration * self.cfg.train.num_envs

    def act_and_step(self, state: TrainState, hparams: Any) -> tuple[TrainState, Transition, jax.Array]:
        """Act in all N envs; returns the new state, the (N,) transitions and whether each ended."""
        key, (key_act, key_end) = draw_keys(state.key, self.exploration.keys_per_step, 2)
        obs = state.env_state.obs
        action, noise = self.exploration.act(self.agent, state.agent, key_act, obs, self.env_steps(state), hparams,
                                             state.noise)
        env_state = step_batch(self.env, state.env_state, action)
        batch = Transition(
            obs_tm1=self.hooks.observe(obs, hparams),
            action=action,
            reward_t=env_state.reward,
            obs_t=self.hooks.observe(env_state.final_obs, hparams),
            discount_t=1.0 - env_state.terminated.astype(jnp.float32),
        )
        done = env_state.terminated | env_state.truncated
        noise = self.exploration.on_episode_end(noise, key_end, done)
        return dataclasses.replace(state, env_state=env_state, key=key, noise=noise), batch, done

    def insert(self, state: TrainState, batch: Transition, done: jax.Array, hparams: Any) -> TrainState:
        """Store the N transitions, as the insert hooks leave them (n-step, relabelled copies)."""
        key, mask, inserts = state.key, None, []
        for hook, hook_state in zip(self.hooks.on_insert, state.inserts, strict=True):
            key, keys = draw_keys(key, hook.keys)
            hook_state, batch, mask = hook.push(hook_state, batch, mask, done, keys, hparams)
            inserts.append(hook_state)
        return dataclasses.replace(state, replay=self.replay.add(state.replay, batch, mask), inserts=tuple(inserts),
                                   key=key)

    def learn(self, state: TrainState, hparams: Any) -> tuple[TrainState, jax.Array]:
        """`updates_per_train` gradient updates, each writing its batch's errors back to the replay
        (new priorities, where prioritised); returns the new state and the summed loss."""
        env_steps = self.env_steps(state)

        def one_update(_, carry):
            agent_state, buffer, key, loss_sum = carry
            key, (key_sample, key_update) = draw_keys(key, 2)
            batch, indices, weights = self.replay.sample(buffer, key_sample, env_steps)
            agent_state, info = self.agent.update(agent_state, key_update, batch, hparams, weights,
                                                  **self.hooks.update_inputs(batch))
            buffer = self.replay.update_priorities(buffer, indices, info["errors"])
            return agent_state, buffer, key, loss_sum + info["loss"]

        carry = (state.agent, state.replay, state.key, jnp.zeros((), jnp.float32))
        agent_state, buffer, key, loss_sum = jax.lax.fori_loop(0, self.cfg.train.updates_per_train, one_update, carry)
        return dataclasses.replace(state, agent=agent_state, replay=buffer, key=key), loss_sum

    def maybe_learn(self, state: TrainState, hparams: Any, iteration: jax.Array | None = None
                    ) -> tuple[TrainState, jax.Array, jax.Array]:
        """`learn` at the iterations the schedule (`train_every`, `learning_starts`) picks, once
        the replay can fill a batch; returns the state, the summed loss and whether it learned.
        `iteration`: () int32, state.iteration, given unbatched where the state is vmapped (a
        sweep's members, all at the same iteration): vmap turns a `lax.cond` on a batched predicate
        into both branches and a select, which would compute the learn at every iteration."""
        t = self.cfg.train
        given = iteration is not None
        iteration = iteration if given else state.iteration
        scheduled = (iteration % t.train_every == 0) & (iteration * t.num_envs >= t.learning_starts)
        can_sample = self.replay.can_sample(state.replay)
        skip = lambda s, h: (s, jnp.zeros((), jnp.float32))  # noqa: E731
        if given:  # the schedule's cond outside, per member's can_sample inside (a select under vmap)
            learn = lambda s, h: jax.lax.cond(can_sample, self.learn, skip, s, h)  # noqa: E731
            state, loss_sum = jax.lax.cond(scheduled, learn, skip, state, hparams)
        else:  # one cond, the predicate unbatched where state.iteration is
            state, loss_sum = jax.lax.cond(scheduled & can_sample, self.learn, skip, state, hparams)
        return state, loss_sum, scheduled & can_sample

    def train_step(self, state: TrainState, hparams: Any, iteration: jax.Array | None = None
                   ) -> tuple[TrainState, dict]:
        """One iteration; `iteration` as `maybe_learn`'s."""
        state, batch, done = self.act_and_step(state, hparams)
        state = self.insert(state, batch, done, hparams)
        state, loss_sum, learned = self.maybe_learn(state, hparams, iteration)
        m = state.env_state.metrics
        episode_window = push_episodes(state.episode_window, m["done"] > 0, m["done_success"] > 0)
        state = dataclasses.replace(state, iteration=state.iteration + 1, episode_window=episode_window)
        return state, {
            "window": {"success": window_success(episode_window), "full": window_full(episode_window),
                       "episodes": episode_window.episodes},
            "episodes": jnp.sum(m["done"]),
            "successes": jnp.sum(m["done_success"]),
            "return_sum": jnp.sum(m["done_return"]),
            "length_sum": jnp.sum(m["done_length"]),
            "updates": learned.astype(jnp.float32) * self.cfg.train.updates_per_train,
            "loss_sum": loss_sum,
        }

    # ---- chunks and whole runs -----------------------------------------------------------
    def greedy_policy(self, agent_state: Any, obs: jax.Array) -> jax.Array:
        return self.agent.greedy(agent_state, obs)

    def evaluate(self, agent_state: Any, key: jax.Array):
        t = self.cfg.train
        env = self.env if self.check_env is None else self.check_env
        return make_evaluate(env, self.greedy_policy, t.eval_envs, t.eval_episodes)(agent_state, key)

    def run_iterations(self, state: TrainState, hparams: Any, first_iteration: jax.Array | None = None
                       ) -> tuple[TrainState, dict, jax.Array]:
        """The training half of `run_chunk`: `chunk_iterations` iterations. Returns the state (its
        key moved on), the chunk's sums of the per-step statistics ({name: () float32}) and the
        key of the chunk's evaluation. `first_iteration`: () int32, state.iteration, given
        unbatched where the state is vmapped (`maybe_learn`); the results are the same."""
        given = first_iteration is not None
        first_iteration = first_iteration if given else state.iteration

        def body(s, iteration):
            return self.train_step(s, hparams, iteration if given else None)

        iterations = first_iteration + jnp.arange(self.cfg.train.chunk_iterations, dtype=jnp.int32)
        state, per_step = jax.lax.scan(body, state, iterations)
        window = per_step.pop("window")
        sums = {k: jnp.sum(v) for k, v in per_step.items()}
        sums.update(window_statistics(window, first_iteration, self.cfg.train.num_envs,
                                      self.cfg.train.stop_train_success))
        key, (key_eval,) = draw_keys(state.key, 1)
        return dataclasses.replace(state, key=key), sums, key_eval

    def report(self, agent_state: Any, iteration: jax.Array, sums: dict, key_eval: jax.Array) -> dict:
        """The evaluation half of `run_chunk`: a greedy evaluation of `agent_state` and the chunk's
        metrics ({name: () float32}) from `run_iterations`' sums, at `iteration` () int32."""
        result = self.evaluate(agent_state, key_eval)
        episodes = jnp.maximum(sums["episodes"], 1.0)
        return {
            "env_steps": (iteration * self.cfg.train.num_envs).astype(jnp.float32),
            "episodes": sums["episodes"],
            "train_success_rate": sums["successes"] / episodes,
            "train_mean_return": sums["return_sum"] / episodes,
            "train_mean_length": sums["length_sum"] / episodes,
            "train_window_success": sums["window_success"],
            "train_window_peak": sums["window_peak"],
            "train_window_reached_episodes": sums["window_reached_episodes"],
            "train_window_reached_env_steps": sums["window_reached_env_steps"],
            "updates": sums["updates"],
            "loss": sums["loss_sum"] / jnp.maximum(sums["updates"], 1.0),
            **{f"eval_{k}": v for k, v in result.as_dict().items()},
        }

    def run_chunk(self, state: TrainState, hparams: Any, chunk: jax.Array | None = None) -> tuple[TrainState, dict]:
        """`chunk_iterations` iterations, then a greedy evaluation; returns chunk-level metrics.
        `run_iterations` then `report`: `jaxrl_robots.run` compiles the two as separate programs.
        `chunk`: () int32, the chunk's index from the run's start, given unbatched where the state
        is vmapped (`maybe_learn`)."""
        first = None if chunk is None else chunk * self.cfg.train.chunk_iterations
        state, sums, key_eval = self.run_iterations(state, hparams, first)
        return state, self.report(state.agent, state.iteration, sums, key_eval)

    def train(self, key: jax.Array, hparams: Any) -> tuple[TrainState, dict]:
        """The whole run as one program: metrics leaves have a leading (num_chunks,) axis."""
        state = self.init(key, hparams)

        def body(s, _):
            # state.iteration stays unbatched where this is vmapped: init's zero, plus ones.
            return self.run_chunk(s, hparams)

        return jax.lax.scan(body, state, None, length=self.cfg.train.num_chunks)

    def train_kept(self, key: jax.Array, hparams: Any) -> tuple[TrainState, Any, jax.Array, dict, Any]:
        """`train`, also keeping the policy that a run directory's policy.npz would hold: the last
        chunk's, or with `train.keep_best` the best chunk's by its greedy check (success rate, ties
        broken by mean return, the earlier chunk on a full tie; as `run.check_score`).

        Returns the final state, the kept policy params, its () int32 chunk index, the metrics
        (leaves (num_chunks,)) and, with `train.policy_history`, every chunk's policy params (leaves
        (num_chunks, ...)), else None. Costs one more copy of the policy's params in the carry.
        `init_kept`, then `chunk_kept` per chunk: a sweep runs those as separate programs.
        """
        chunks = jnp.arange(self.cfg.train.num_chunks, dtype=jnp.int32)
        carry = self.init_kept(key, hparams)
        (state, (params, kept_chunk, _, _)), (metrics, history) = jax.lax.scan(
            lambda c, chunk: self.chunk_kept(c, hparams, chunk), carry, chunks)
        return state, params, kept_chunk, metrics, history

    def init_kept(self, key: jax.Array, hparams: Any) -> tuple[TrainState, tuple]:
        """`train_kept`'s carry before its first chunk: the initial state and the kept policy
        (params, () int32 chunk -1, () float32 success and return -inf)."""
        state = self.init(key, hparams)
        minus_inf = jnp.asarray(-jnp.inf, jnp.float32)
        return state, (getattr(state.agent, self.agent.policy_field), jnp.asarray(-1, jnp.int32), minus_inf, minus_inf)

    def chunk_kept(self, carry: tuple[TrainState, tuple], hparams: Any, chunk: jax.Array
                   ) -> tuple[tuple[TrainState, tuple], tuple[dict, Any]]:
        """One chunk of `train_kept` at () int32 index `chunk`: the carry after it, and its metrics
        and (with `train.policy_history`) its policy params, else None."""
        state, (params, kept_chunk, kept_success, kept_return) = carry
        state, metrics = self.run_chunk(state, hparams, chunk)
        success, mean_return = metrics["eval_success_rate"], metrics["eval_mean_return"]
        better = (success > kept_success) | ((success == kept_success) & (mean_return > kept_return))
        take = better if self.cfg.train.keep_best else jnp.asarray(True)
        new = (getattr(state.agent, self.agent.policy_field), chunk, success, mean_return)
        kept = jax.tree.map(lambda a, b: jnp.where(take, a, b), new, (params, kept_chunk, kept_success, kept_return))
        history = new[0] if self.cfg.train.policy_history else None
        return (state, kept), (metrics, history)



def make_train(env: Env, agent: Agent, cfg: Config, check_env: Env | None = None) -> Trainer:
    """Bind an env (wrapped in auto-reset here), an agent and a config into a `Trainer`, choosing
    the replay, the exploration and the hooks once. A feature the config asks for that the env or
    the agent lacks (a teacher, a goal to relabel, an action mask; see `protocols`) is a one-line
    `ConfigError` naming the missing method. `check_env` (built from `env.check_params`) runs the
    in-run greedy check in place of `env`; it must observe and act as `env` does."""
    wrapped = env if isinstance(env, AutoReset) else AutoReset(env)
    agent, hooks = make_hooks(wrapped, agent, cfg)
    if check_env is not None:
        check = f"env.check_params = {dict(cfg.env.check_params)}"
        if (check_env.spec.obs_shape, check_env.spec.action) != (env.spec.obs_shape, env.spec.action):
            raise ConfigError(f"{check}: must keep the training env's observation and action (observation "
                              f"{check_env.spec.obs_shape} and {check_env.spec.action} against "
                              f"{env.spec.obs_shape} and {env.spec.action})")
        if action_mask_asked(cfg):  # make_hooks bound the training env's mask into the agent
            raise ConfigError(f"{check}: the check would act under the training env's action mask "
                              "(dqn.action_mask = true); drop one of the two")
        check_env = check_env if isinstance(check_env, AutoReset) else AutoReset(check_env)
    return Trainer(env=wrapped, agent=agent, cfg=cfg, replay=make_replay(cfg), exploration=make_exploration(cfg),
                   hooks=hooks, check_env=check_env)
