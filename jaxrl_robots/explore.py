"""Exploration: epsilon schedules and epsilon-greedy action choice; action noise for the DDPG family
(Ornstein-Uhlenbeck, and the spherical-robot paper's per-episode sinusoid); and one exploration
object per kind (`make_exploration`), which is how the training loop acts.

An exploration object has a per-env noise state (None where the agent draws its own) and
declares how many PRNG keys it draws from the run's key: `init_keys` at the start of a run,
`keys_per_step` each iteration (the first for `act`, a second, where drawn, for
`on_episode_end`):

    init(key, num_envs, action_shape)                     -> noise state
    act(agent, agent_state, key, obs, env_steps, hparams, noise_state) -> (actions, noise state)
    on_episode_end(noise_state, key, done)                -> noise state after a step whose ended
                                                             episodes are done (N,) bool

The sinusoid noise is seeds/002's section 3, eqs. (3.1)-(3.5). At the start of each episode, per
env, A, omega, sigma ~ N(0, 1) and one phase phi_j ~ U(-pi, pi) per action dimension (the paper's
phi_p, phi_w for its two torques) are drawn and kept for the episode; at each step the noise on
action dimension j is eps_j ~ N(mu_j, sigma^2), mu_j = A sin(omega t + phi_j), t the time in the
episode in seconds (steps * dt), with |sigma| as the std (the paper draws it from N(0, 1) too).
Whether the episode gets this noise at all is drawn once at its start, with probability p(n),
n the episodes finished so far in the whole run, all envs together:

    p(n) = 1 - (1 - p_min) n / decay_episodes  for n < decay_episodes,  p_min after.   (3.5)

Two readings of the paper are ours. (3.5) as printed, "-18.75e-5 n + 1, n < 1500; 0.25,
n >= 1500", is inconsistent: that line is at 0.72 at n = 1500 and reaches 0.25 only at n = 4000;
the default decay_episodes = 4000 keeps the printed slope and the stated "decreases linearly to
0.25, and then remains constant". And "random variables are added with some probability p(n),
depending on the episode number" could mean a coin per step; we draw it per episode, because p
depends only on the episode number and every other quantity of the noise (A, omega, sigma, the
phases) is fixed per episode: the noise is an episode-long sinusoidal excursion, which a coin
per step would chop into pieces averaging 1 / (1 - p) steps (1.3 steps at p = 0.25). (The
paper's Algorithm 1 forms the noise inside its per-step loop, line 7; that fits both readings,
since the eps_j of (3.3)-(3.4) are drawn per step in both.)
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from envs_mjx.core import pytree_dataclass
from jaxrl_robots.config import Config


@pytree_dataclass
class SinusoidNoise:
    """Per-env state of the sinusoid noise: the episode's draws, its step count, and the run's episodes."""

    amplitude: jax.Array  # (N,) float32, A ~ N(0, 1), action half-ranges
    omega: jax.Array  # (N,) float32, omega ~ N(0, 1), rad/s
    sigma: jax.Array  # (N,) float32, sigma ~ N(0, 1); |sigma| is the std around the sinusoid, half-ranges
    phase: jax.Array  # (N, action_dim) float32, phi_j ~ U(-pi, pi), rad
    noisy: jax.Array  # (N,) bool, whether this episode is explored (probability p(n) at its start)
    steps: jax.Array  # (N,) int32, env steps taken so far in the episode
    episodes: jax.Array  # () int32, episodes finished so far in the whole run, all envs: the n of eq. 3.5


def linear_epsilon(step: jax.Array, start: jax.Array, end: jax.Array, decay_steps: jax.Array) -> jax.Array:
    """Epsilon falling linearly from `start` to `end` over `decay_steps` env steps, then flat."""
    frac = jnp.clip(step.astype(jnp.float32) / jnp.maximum(decay_steps, 1.0), 0.0, 1.0)
    return start + frac * (end - start)


def epsilon_greedy(key: jax.Array, q: jax.Array, epsilon: jax.Array, allowed: jax.Array | None = None) -> jax.Array:
    """Greedy action with probability 1 - epsilon, else uniform; with `allowed` (N, A) bool (each
    row with at least one True), both only among the allowed actions.

    q: (N, A) float32; epsilon: () or (N,). Returns (N,) int32.
    """
    key_explore, key_action = jax.random.split(key)
    n, num_actions = q.shape
    if allowed is None:
        random = jax.random.randint(key_action, (n,), 0, num_actions, jnp.int32)
    else:
        q = jnp.where(allowed, q, -jnp.inf)
        random = jax.random.categorical(key_action, jnp.where(allowed, 0.0, -jnp.inf), axis=-1).astype(jnp.int32)
    greedy = jnp.argmax(q, axis=-1).astype(jnp.int32)
    explore = jax.random.uniform(key_explore, (n,)) < epsilon
    return jnp.where(explore, random, greedy)


def ou_step(noise: jax.Array, key: jax.Array, theta: float, sigma: jax.Array) -> jax.Array:
    """One env step of Ornstein-Uhlenbeck noise, x' = (1 - theta) x + sigma eps, eps ~ N(0, 1).

    The discrete process of Lillicrap et al. (2016) with dt = 1 step; its stationary std is
    sigma / sqrt(theta (2 - theta)) (2.6 sigma at theta = 0.15), and successive values are
    correlated over about 1 / theta steps. noise: (N, action_dim); sigma: () or (N, 1).
    """
    return (1.0 - theta) * noise + sigma * jax.random.normal(key, noise.shape, noise.dtype)


def sinusoid_probability(episodes: jax.Array, p_min: float, decay_episodes: int) -> jax.Array:
    """p(n) of eq. 3.5: 1 at n = 0, linearly down to `p_min` at n = `decay_episodes`, then flat. () float32."""
    return linear_epsilon(episodes, 1.0, p_min, decay_episodes)


def draw_sinusoid(key: jax.Array, num_envs: int, action_dim: int, probability: jax.Array,
                  episodes: jax.Array) -> SinusoidNoise:
    """Fresh episode draws for all `num_envs` envs (steps 0), each noisy with `probability`."""
    key_normal, key_phase, key_noisy = jax.random.split(key, 3)
    amplitude, omega, sigma = jax.random.normal(key_normal, (3, num_envs), jnp.float32)
    return SinusoidNoise(
        amplitude=amplitude, omega=omega, sigma=sigma,
        phase=jax.random.uniform(key_phase, (num_envs, action_dim), jnp.float32, -jnp.pi, jnp.pi),
        noisy=jax.random.uniform(key_noisy, (num_envs,)) < probability,
        steps=jnp.zeros((num_envs,), jnp.int32),
        episodes=jnp.asarray(episodes, jnp.int32),
    )


def init_sinusoid(key: jax.Array, num_envs: int, action_dim: int) -> SinusoidNoise:
    """The state at the start of a run: every env at the start of an episode, n = 0 (so p = 1)."""
    return draw_sinusoid(key, num_envs, action_dim, jnp.float32(1.0), jnp.zeros((), jnp.int32))


def sinusoid_noise(state: SinusoidNoise, key: jax.Array, dt: float) -> jax.Array:
    """This step's noise, eqs. 3.1-3.4: eps_j ~ N(A sin(omega t + phi_j), sigma^2), t = steps * dt
    seconds, and 0 in envs whose episode is not noisy. (N, action_dim) float32, action half-ranges."""
    t = state.steps.astype(jnp.float32) * dt
    mean = state.amplitude[:, None] * jnp.sin(state.omega[:, None] * t[:, None] + state.phase)
    eps = mean + jnp.abs(state.sigma)[:, None] * jax.random.normal(key, state.phase.shape, jnp.float32)
    return jnp.where(state.noisy[:, None], eps, 0.0)


def next_sinusoid(state: SinusoidNoise, key: jax.Array, done: jax.Array, p_min: float,
                  decay_episodes: int) -> SinusoidNoise:
    """After an env step: count the episodes that ended (done (N,) bool) and redraw their envs'
    noise, each noisy with p(n) at the new count; the others advance one step, draws kept."""
    episodes = state.episodes + jnp.sum(done, dtype=jnp.int32)
    fresh = draw_sinusoid(key, *state.phase.shape, sinusoid_probability(episodes, p_min, decay_episodes), episodes)
    return SinusoidNoise(
        amplitude=jnp.where(done, fresh.amplitude, state.amplitude),
        omega=jnp.where(done, fresh.omega, state.omega),
        sigma=jnp.where(done, fresh.sigma, state.sigma),
        phase=jnp.where(done[:, None], fresh.phase, state.phase),
        noisy=jnp.where(done, fresh.noisy, state.noisy),
        steps=jnp.where(done, 0, state.steps + 1),
        episodes=episodes,
    )


@dataclasses.dataclass(frozen=True)
class AgentDraws:
    """Exploration the agent's own `act` draws from its key, with no state in the loop."""

    init_keys = 0
    keys_per_step = 1

    def init(self, key: jax.Array | None, num_envs: int, action_shape: tuple[int, ...]) -> None:
        del key, num_envs, action_shape

    def act(self, agent: Any, agent_state: Any, key: jax.Array, obs: jax.Array, env_steps: jax.Array, hparams: Any,
            noise_state: None) -> tuple[jax.Array, None]:
        """(N,) int32 or (N, d) float32 actions for obs (N, obs_dim)."""
        return agent.act(agent_state, key, obs, env_steps, hparams), noise_state

    def on_episode_end(self, noise_state: None, key: jax.Array | None, done: jax.Array) -> None:
        del key, done
        return noise_state


@dataclasses.dataclass(frozen=True)
class EpsilonGreedy(AgentDraws):
    """DQN: epsilon-greedy on the agent's schedule (`linear_epsilon` of the hparams' eps_*)."""


@dataclasses.dataclass(frozen=True)
class GaussianNoise(AgentDraws):
    """DDPG family: fresh N(0, noise_std^2) per step and action dimension, in half-ranges."""


@dataclasses.dataclass(frozen=True)
class OUNoise:
    """Ornstein-Uhlenbeck noise (`ou_step`), state (N, d) float32: each env's process carries over
    its episode's steps and restarts at 0 when the episode ends."""

    theta: float
    init_keys = 0
    keys_per_step = 1

    def init(self, key: jax.Array | None, num_envs: int, action_shape: tuple[int, ...]) -> jax.Array:
        del key
        return jnp.zeros((num_envs, *action_shape), jnp.float32)

    def act(self, agent: Any, agent_state: Any, key: jax.Array, obs: jax.Array, env_steps: jax.Array, hparams: Any,
            noise_state: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(N, d) actions: mu(obs) plus this step's noise, which is also the new state."""
        noise = ou_step(noise_state, key, self.theta, hparams.noise_std)
        return agent.act(agent_state, key, obs, env_steps, hparams, noise=noise), noise

    def on_episode_end(self, noise_state: jax.Array, key: jax.Array | None, done: jax.Array) -> jax.Array:
        del key
        return jnp.where(done[:, None], 0.0, noise_state)


@dataclasses.dataclass(frozen=True)
class Sinusoid:
    """seeds/002's per-episode sinusoid plus Gaussian noise (`sinusoid_noise`), scaled by the
    hparams' noise_std; state a `SinusoidNoise`, redrawn per env when its episode ends."""

    dt: float
    p_min: float
    decay_episodes: int
    init_keys = 1
    keys_per_step = 2

    def init(self, key: jax.Array, num_envs: int, action_shape: tuple[int, ...]) -> SinusoidNoise:
        return init_sinusoid(key, num_envs, action_shape[0])

    def act(self, agent: Any, agent_state: Any, key: jax.Array, obs: jax.Array, env_steps: jax.Array, hparams: Any,
            noise_state: SinusoidNoise) -> tuple[jax.Array, SinusoidNoise]:
        """(N, d) actions; the episode's draws stay as they are until it ends."""
        noise = hparams.noise_std * sinusoid_noise(noise_state, key, self.dt)
        return agent.act(agent_state, key, obs, env_steps, hparams, noise=noise), noise_state

    def on_episode_end(self, noise_state: SinusoidNoise, key: jax.Array, done: jax.Array) -> SinusoidNoise:
        return next_sinusoid(noise_state, key, done, self.p_min, self.decay_episodes)


Exploration = EpsilonGreedy | GaussianNoise | OUNoise | Sinusoid


def make_exploration(cfg: Config) -> Exploration:
    """Epsilon-greedy for agent.algo = "dqn"; else the DDPG family's `explore.noise`."""
    e = cfg.explore
    if cfg.agent.algo == "dqn":
        return EpsilonGreedy()
    if e.noise == "ou":
        return OUNoise(theta=e.ou_theta)
    if e.noise == "sinusoid":
        return Sinusoid(dt=e.sinusoid_dt, p_min=e.sinusoid_p_min, decay_episodes=e.sinusoid_decay_episodes)
    return GaussianNoise()
