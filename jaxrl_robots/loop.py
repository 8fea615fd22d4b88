"""The generic off-policy training step and `make_train(env, agent, cfg)`.

One iteration, for all N envs at once: act (policy + exploration), step the envs, insert the N
transitions, and every `train_every` iterations run `updates_per_train` gradient updates. A chunk
is a `lax.scan` of iterations followed by a greedy evaluation; the host touches the program only
between chunks. Nothing here knows which robot it trains.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from envs_mjx.core import AutoReset, Env, find_hook, pytree_dataclass, step_batch
from jaxrl_robots import agents, explore, hindsight, imitation, replay
from jaxrl_robots.config import Config, ConfigError, at_least_in_run
from jaxrl_robots.evaluate import make_evaluate
from jaxrl_robots.replay import Transition


@pytree_dataclass
class TrainState:
    agent: Any  # the agent's state (params, target params, optimiser state)
    replay: Any  # replay.Buffer, replay.TwoBucket or replay.Prioritized
    env_state: Any  # envs_mjx.core.State with leaves (N, ...)
    key: jax.Array  # PRNG key of the run
    iteration: jax.Array  # () int32, iterations done (each N env steps)
    window: Any = None  # replay.NStepWindow when replay.n_step > 1, else None
    noise: Any = None  # explore.noise = "ou": the (N, action_dim) Ornstein-Uhlenbeck state; "sinusoid":
    #                    an explore.SinusoidNoise (per-env episode draws); "gaussian": None
    goals: Any = None  # hindsight.GoalWindow when replay.hindsight_horizon > 0, else None
    episode_window: Any = None  # EpisodeWindow: the outcomes of the last train.train_window training episodes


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
    agent: Any
    cfg: Config

    # ---- initial state -------------------------------------------------------------------
    def init(self, key: jax.Array, hparams: Any) -> TrainState:
        key_agent, key_env, key_run = jax.random.split(key, 3)
        env_state = jax.vmap(self.env.reset)(jax.random.split(key_env, self.cfg.train.num_envs))
        agent_state = self.agent.init(key_agent)
        if self.cfg.agent.obs_features > 0:  # static; when off, the program is as before
            agent_state = self.agent.restrict_obs(agent_state, self.visible(hparams))
        if self.cfg.imitation.steps > 0:  # static; when off, the keys and the program are as before
            key_run, key_imitation = jax.random.split(key_run)
            agent_state, _ = imitation.pretrain(self.env, imitation.teacher_of(self.env), self.agent, agent_state,
                                                key_imitation, self.cfg.imitation, self.cfg.train.num_envs)
        example = Transition(
            obs_tm1=env_state.obs[0],
            action=jnp.zeros_like(self.agent.greedy(agent_state, env_state.obs[:1])[0]),  # int32 or (d,) float32
            reward_t=jnp.zeros((), jnp.float32),
            obs_t=env_state.obs[0],
            discount_t=jnp.zeros((), jnp.float32),
        )
        r = self.cfg.replay
        if r.kind == "two_bucket":
            buffer = replay.init_two_bucket(example, r.capacity, r.win_capacity)
        elif r.kind == "prioritized":
            buffer = replay.init_prioritized(example, r.capacity)
        else:
            buffer = replay.init_buffer(example, r.capacity)
        window = goals = None
        example_batch = jax.tree.map(lambda x: jnp.zeros((self.cfg.train.num_envs,) + x.shape, x.dtype), example)
        if r.n_step > 1:
            window = replay.init_nstep(example_batch, r.n_step)
        if r.hindsight_horizon > 0:
            goals = hindsight.init_window(example_batch, r.hindsight_horizon)
        noise = None
        if self.cfg.explore.noise == "ou":
            noise = jnp.zeros((self.cfg.train.num_envs, *example.action.shape), jnp.float32)
        elif self.cfg.explore.noise == "sinusoid":  # static; the other modes draw the same keys as before
            key_run, key_noise = jax.random.split(key_run)
            noise = explore.init_sinusoid(key_noise, self.cfg.train.num_envs, example.action.shape[0])
        return TrainState(agent=agent_state, replay=buffer, env_state=env_state, key=key_run,
                          iteration=jnp.zeros((), jnp.int32), window=window, noise=noise, goals=goals,
                          episode_window=init_episode_window(self.cfg.train.train_window))

    def visible(self, hparams: Any) -> jax.Array:
        """() float32: the leading observation features the learner reads (agent.obs_features)."""
        return agents.visible_features(hparams.obs_features, self.agent.obs_dim)

    def stored_obs(self, obs: jax.Array, hparams: Any) -> jax.Array:
        """(N, obs_dim) observations as the replay keeps them: with agent.obs_features set, only the
        features the networks read (the others 0, so their weights get no gradient)."""
        if self.cfg.agent.obs_features > 0:  # static; a sweep over it builds from `sweep.program_config`
            return agents.mask_obs(obs, self.visible(hparams))
        return obs

    # ---- one iteration -------------------------------------------------------------------
    def env_steps(self, state: TrainState) -> jax.Array:
        return state.iteration * self.cfg.train.num_envs

    def action_noise(self, noise_state: Any, key: jax.Array, hparams: Any) -> tuple[Any, jax.Array | None]:
        """This step's exploration noise (N, action_dim) in action half-ranges, and the noise state
        it leaves; None for "gaussian", whose fresh noise the agent draws itself."""
        e = self.cfg.explore
        if e.noise == "ou":
            noise = explore.ou_step(noise_state, key, e.ou_theta, hparams.noise_std)
            return noise, noise
        if e.noise == "sinusoid":
            return noise_state, hparams.noise_std * explore.sinusoid_noise(noise_state, key, e.sinusoid_dt)
        return noise_state, None

    def end_episodes(self, noise_state: Any, key: jax.Array | None, done: jax.Array) -> Any:
        """The noise state after a step whose ended episodes are `done` (N,): OU restarts at 0 there,
        the sinusoid redraws there (and counts them)."""
        e = self.cfg.explore
        if e.noise == "ou":
            return jnp.where(done[:, None], 0.0, noise_state)  # each episode's process starts at 0
        if e.noise == "sinusoid":
            return explore.next_sinusoid(noise_state, key, done, e.sinusoid_p_min, e.sinusoid_decay_episodes)
        return noise_state

    def act_and_step(self, state: TrainState, hparams: Any) -> tuple[TrainState, Transition, jax.Array]:
        """Act in all N envs; returns the new state, the (N,) transitions and whether each ended."""
        if self.cfg.explore.noise == "sinusoid":  # static; the other modes keep their keys as before
            key, key_act, key_redraw = jax.random.split(state.key, 3)
        else:
            (key, key_act), key_redraw = jax.random.split(state.key), None
        obs = state.env_state.obs
        noise_state, noise = self.action_noise(state.noise, key_act, hparams)
        if noise is None:
            action = self.agent.act(state.agent, key_act, obs, self.env_steps(state), hparams)
        else:
            action = self.agent.act(state.agent, key_act, obs, self.env_steps(state), hparams, noise=noise)
        env_state = step_batch(self.env, state.env_state, action)
        batch = Transition(
            obs_tm1=self.stored_obs(obs, hparams),
            action=action,
            reward_t=env_state.reward,
            obs_t=self.stored_obs(env_state.final_obs, hparams),
            discount_t=1.0 - env_state.terminated.astype(jnp.float32),
        )
        done = env_state.terminated | env_state.truncated
        noise_state = self.end_episodes(noise_state, key_redraw, done)
        return dataclasses.replace(state, env_state=env_state, key=key, noise=noise_state), batch, done

    def insert(self, state: TrainState, batch: Transition, done: jax.Array, hparams: Any) -> TrainState:
        """Store the N transitions (as n-step transitions once the window is full, if n_step > 1;
        with hindsight relabelling, also N relabelled ones from `replay.hindsight_horizon` steps ago)."""
        mask = None
        window, goals, key = state.window, state.goals, state.key
        if window is not None:
            window, batch, mask = replay.push_nstep(window, batch, done, hparams.gamma)
        if goals is not None:  # static; when off, the keys and the program are as before
            key, key_goal = jax.random.split(key)
            goals, relabelled, valid = hindsight.push(goals, batch, key_goal, hindsight.hindsight_of(self.env))
            batch = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), batch, relabelled)
            mask = jnp.concatenate([jnp.ones_like(valid), valid])
        if isinstance(state.replay, replay.TwoBucket):
            buffer = replay.add_two_bucket(state.replay, batch, mask)
        elif isinstance(state.replay, replay.Prioritized):
            buffer = replay.add_prioritized(state.replay, batch, self.cfg.replay.alpha, mask)
        else:
            buffer = replay.add_batch(state.replay, batch, mask)
        return dataclasses.replace(state, replay=buffer, window=window, goals=goals, key=key)

    def sample(self, buffer: Any, key: jax.Array, env_steps: jax.Array) -> tuple[Transition, jax.Array, jax.Array]:
        """A batch, its (B,) slots (prioritised replay only, else zeros) and (B,) importance weights."""
        r = self.cfg.replay
        if isinstance(buffer, replay.Prioritized):
            beta = replay.linear_beta(env_steps, r.beta_start, r.beta_steps or self.cfg.train.total_env_steps)
            return replay.sample_prioritized(buffer, key, r.batch_size, beta)
        if isinstance(buffer, replay.TwoBucket):
            batch = replay.sample_two_bucket(buffer, key, r.batch_size)
        else:
            batch = replay.sample_uniform(buffer, key, r.batch_size)
        return batch, jnp.zeros((r.batch_size,), jnp.int32), jnp.ones((r.batch_size,), jnp.float32)

    def learn(self, state: TrainState, hparams: Any) -> tuple[TrainState, jax.Array]:
        """`updates_per_train` gradient updates (each re-prioritising its batch under prioritised
        replay); returns the new state and the summed loss."""
        r = self.cfg.replay
        env_steps = self.env_steps(state)

        def one_update(_, carry):
            agent_state, buffer, key, loss_sum = carry
            key, key_sample, key_update = jax.random.split(key, 3)
            batch, indices, weights = self.sample(buffer, key_sample, env_steps)
            demo = {}
            if self.cfg.imitation.margin_weight > 0:  # static; when off, the program is as before
                demo = {"demo_action": imitation.teacher_of(self.env)(batch.obs_tm1).astype(jnp.int32)}
            agent_state, info = self.agent.update(agent_state, key_update, batch, hparams, weights, **demo)
            if isinstance(buffer, replay.Prioritized):
                buffer = replay.update_priorities(buffer, indices, info["errors"], r.alpha, r.priority_eps)
            return agent_state, buffer, key, loss_sum + info["loss"]

        carry = (state.agent, state.replay, state.key, jnp.zeros((), jnp.float32))
        agent_state, buffer, key, loss_sum = jax.lax.fori_loop(0, self.cfg.train.updates_per_train, one_update, carry)
        return dataclasses.replace(state, agent=agent_state, replay=buffer, key=key), loss_sum

    def maybe_learn(self, state: TrainState, hparams: Any) -> tuple[TrainState, jax.Array, jax.Array]:
        t = self.cfg.train
        due = (state.iteration % t.train_every == 0) & (self.env_steps(state) >= t.learning_starts)
        due = due & replay.can_sample(state.replay, self.cfg.replay.batch_size)
        skip = lambda s, h: (s, jnp.zeros((), jnp.float32))  # noqa: E731
        state, loss_sum = jax.lax.cond(due, self.learn, skip, state, hparams)
        return state, loss_sum, due

    def train_step(self, state: TrainState, hparams: Any) -> tuple[TrainState, dict]:
        state, batch, done = self.act_and_step(state, hparams)
        state = self.insert(state, batch, done, hparams)
        state, loss_sum, learned = self.maybe_learn(state, hparams)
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
        return make_evaluate(self.env, self.greedy_policy, t.eval_envs, t.eval_episodes)(agent_state, key)

    def run_iterations(self, state: TrainState, hparams: Any) -> tuple[TrainState, dict, jax.Array]:
        """The training half of `run_chunk`: `chunk_iterations` iterations. Returns the state (its
        key moved on), the chunk's sums of the per-step statistics ({name: () float32}) and the
        key of the chunk's evaluation."""

        def body(s, _):
            return self.train_step(s, hparams)

        first_iteration = state.iteration
        state, per_step = jax.lax.scan(body, state, None, length=self.cfg.train.chunk_iterations)
        window = per_step.pop("window")
        sums = {k: jnp.sum(v) for k, v in per_step.items()}
        sums.update(window_statistics(window, first_iteration, self.cfg.train.num_envs,
                                      self.cfg.train.stop_train_success))
        key, key_eval = jax.random.split(state.key)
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

    def run_chunk(self, state: TrainState, hparams: Any) -> tuple[TrainState, dict]:
        """`chunk_iterations` iterations, then a greedy evaluation; returns chunk-level metrics.
        `run_iterations` then `report`: `jaxrl_robots.run` compiles the two as separate programs."""
        state, sums, key_eval = self.run_iterations(state, hparams)
        return state, self.report(state.agent, state.iteration, sums, key_eval)

    def train(self, key: jax.Array, hparams: Any) -> tuple[TrainState, dict]:
        """The whole run as one program: metrics leaves have a leading (num_chunks,) axis."""
        state = self.init(key, hparams)

        def body(s, _):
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
        state, metrics = self.run_chunk(state, hparams)
        success, mean_return = metrics["eval_success_rate"], metrics["eval_mean_return"]
        better = (success > kept_success) | ((success == kept_success) & (mean_return > kept_return))
        take = better if self.cfg.train.keep_best else jnp.asarray(True)
        new = (getattr(state.agent, self.agent.policy_field), chunk, success, mean_return)
        kept = jax.tree.map(lambda a, b: jnp.where(take, a, b), new, (params, kept_chunk, kept_success, kept_return))
        history = new[0] if self.cfg.train.policy_history else None
        return (state, kept), (metrics, history)


def make_train(env: Env, agent: Any, cfg: Config) -> Trainer:
    """Bind an env (wrapped in auto-reset here), an agent and a config into a `Trainer`.

    With `imitation.steps > 0` or `imitation.margin_weight > 0` the env must offer a teacher
    (`demonstration_policy()`), else a `ConfigError`; with `dqn.action_mask` an `action_mask(obs)`,
    which is bound into the agent here."""
    wrapped = env if isinstance(env, AutoReset) else AutoReset(env)
    for field, value in (("steps", cfg.imitation.steps), ("margin_weight", cfg.imitation.margin_weight)):
        if value > 0 and imitation.teacher_of(wrapped) is None:
            raise ConfigError(f"imitation.{field} = {value}: env {cfg.env.name!r} has no teacher "
                              f"(demonstration_policy); set imitation.{field} = 0")
    if cfg.replay.hindsight_horizon > 0 and hindsight.hindsight_of(wrapped) is None:
        raise ConfigError(f"replay.hindsight_horizon = {cfg.replay.hindsight_horizon}: env {cfg.env.name!r} has no "
                          f"goal to relabel (achieved_goal and relabel); set replay.hindsight_horizon = 0")
    if cfg.dqn.action_mask:
        mask = find_hook(wrapped, "action_mask")
        if mask is None:
            raise ConfigError(f"dqn.action_mask = true: env {cfg.env.name!r} has no action_mask(obs); "
                              f"set dqn.action_mask = false")
        agent = dataclasses.replace(agent, action_mask=mask)
    return Trainer(env=wrapped, agent=agent, cfg=cfg)
