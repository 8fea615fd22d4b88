"""Experiment configuration: frozen dataclasses, TOML loading, `--set a.b=value` overrides, validation.

One TOML file per experiment, with the sections below; anything not given takes its default.
Every error names the field and what is allowed (`ConfigError`).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing
from pathlib import Path
from typing import Any

import numpy as np


class ConfigError(ValueError):
    """A config value is unknown, of the wrong type or out of range; the message names the field."""


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    name: str = "panda_reach"  # registry name, see envs_mjx.make
    params: tuple = ()  # env setting overrides as (name, value) pairs; TOML: a table [env.params]


@dataclasses.dataclass(frozen=True)
class AgentConfig:
    algo: str = "dqn"  # "dqn" (discrete actions), "ddpg", "td3" or "d4pg" (continuous actions)
    double: bool = True  # Double DQN target (online argmax, target value) instead of max
    hidden: tuple = (64, 64, 64)  # hidden layer widths
    layer_norm: bool = False  # layer norm after each hidden affine
    loss: str = "huber"  # "huber" or "mse" on the TD error
    huber_delta: float = 1.0  # Huber transition point, in reward units
    advantage_alpha: float = 0.0  # DQN: advantage learning (Bellemare et al. 2016): the target
    #                               minus alpha (max_b Q(s, b) - Q(s, a)) of the target net; 0 = off
    shaping: float = 0.0  # potential-based reward shaping (Ng et al. 1999) of sampled batches: the
    #                       reward plus gamma d Phi(s') - Phi(s), Phi = shaping * env.potential(obs);
    #                       it leaves the optimal policy as it is; 0 = off
    lr: float = 1e-3  # Adam learning rate (DDPG/TD3: the critic's)
    gamma: float = 0.99  # discount per env step
    max_grad_norm: float = 10.0  # global-norm gradient clip; 0 turns clipping off
    target_update: str = "hard"  # "hard" (copy every target_period updates) or "soft" (Polyak)
    target_period: int = 500  # gradient updates between hard target copies
    tau: float = 0.005  # Polyak factor per update for soft target updates
    dueling: bool = False  # DQN: value and advantage streams, Q = V + A - mean(A) (Wang et al. 2016);
    #                        each stream has its own last hidden layer of width hidden[-1]
    distributional: bool = False  # C51: a categorical return distribution per action (Bellemare et al. 2017)
    num_atoms: int = 51  # C51 / D4PG support size
    v_min: float = -10.0  # C51 / D4PG support, lowest return
    v_max: float = 10.0  # C51 / D4PG support, highest return
    actor_lr: float = 1e-3  # DDPG/TD3: the actor's Adam learning rate
    actor_preact_l2: float = 0.0  # DDPG family: weight of the mean squared pre-tanh output in the actor's loss,
    #                               which keeps tanh off its bounds, where its gradient vanishes (0 = off)
    policy_delay: int = 2  # TD3: critic updates per actor update
    target_noise: float = 0.2  # TD3: target-action noise std, in action half-ranges
    target_noise_clip: float = 0.5  # TD3: clip of that noise, in action half-ranges
    critic_action_layer: int = 0  # DDPG family: 0 = action at the critic's input, 1 = after its first hidden layer
    actor_hidden: tuple = ()  # DDPG family: the actor's hidden widths; () = agent.hidden
    critic_hidden: tuple = ()  # DDPG family: the critic's hidden widths; () = agent.hidden
    actor_branch_layer: int = 0  # DDPG family: 0 = one actor MLP; k >= 1 = the first k hidden layers
    #                              shared, then per action dim its own remaining layers and scalar output
    #                              (seeds/002 Fig. 6: 3)
    actor_layer_norm: bool = False  # DDPG family: layer norm in the actor's hidden layers also when
    #                                 agent.layer_norm (both networks) is off (seeds/002: the actor only)
    obs_features: int = 0  # the learner reads only the first k observation features (0 = all): the
    #                        networks' weights on the rest start at 0 and stay there, so a sweep may
    #                        vary k in one program (seeds/002 Table 3: 36 + 2n features for n points)
    action_mask: bool = False  # DQN: choose only among the actions the env's action_mask(obs) allows
    #                            (greedy, exploring and bootstrap actions); the env must have one

    @property
    def actor_widths(self) -> tuple:
        """The actor's hidden widths: `actor_hidden`, or `hidden` when that is empty."""
        return self.actor_hidden or self.hidden

    @property
    def critic_widths(self) -> tuple:
        """The critic's hidden widths: `critic_hidden`, or `hidden` when that is empty."""
        return self.critic_hidden or self.hidden


@dataclasses.dataclass(frozen=True)
class ExploreConfig:
    eps_start: float = 1.0  # epsilon at the first env step
    eps_end: float = 0.05  # epsilon after the decay
    eps_decay_steps: int = 1_000_000  # env steps (all envs together) over which epsilon falls
    noise_std: float = 0.1  # DDPG family: the noise's per-step std (OU: its sigma; sinusoid: a factor on
    #                         the paper's noise, 1 = seeds/002), in action half-ranges
    noise: str = "gaussian"  # DDPG family: "gaussian" (independent per step), "ou" (Ornstein-Uhlenbeck) or
    #                          "sinusoid" (seeds/002 eqs. 3.1-3.5: a sinusoid drawn per episode, plus Gaussian)
    ou_theta: float = 0.15  # OU: mean reversion per env step (Lillicrap et al. 2016: 0.15)
    sinusoid_dt: float = 0.05  # sinusoid: seconds per env step, the t of eq. 3.1 (t = steps in the episode * dt)
    sinusoid_p_min: float = 0.25  # sinusoid: the probability p(n) that an episode is noisy, after the decay
    sinusoid_decay_episodes: int = 4000  # sinusoid: episodes (all envs) over which p(n) falls from 1 to p_min.
    #   Eq. 3.5 as printed, p = -18.75e-5 n + 1 for n < 1500 and 0.25 after, is inconsistent (the line
    #   is at 0.72 at n = 1500 and reaches 0.25 at n = 4000); the default keeps the slope.


@dataclasses.dataclass(frozen=True)
class ReplayConfig:
    kind: str = "two_bucket"  # "uniform", "two_bucket" (win/lose, seeds/000 section II) or "prioritized"
    capacity: int = 200_000  # transitions kept (the "lose" bucket for two_bucket)
    win_capacity: int = 50_000  # transitions kept in the "win" bucket
    batch_size: int = 256  # transitions per gradient update
    n_step: int = 1  # n-step returns (1: the one-step target of DQN)
    alpha: float = 0.6  # prioritized: priority exponent (0 = uniform)
    beta_start: float = 0.4  # prioritized: importance-weight exponent at step 0, annealed linearly to 1
    beta_steps: int = 0  # prioritized: env steps over which beta reaches 1; 0 = the whole run
    priority_eps: float = 1e-6  # prioritized: added to |TD error| so no priority is zero
    # Hindsight relabelling (jaxrl_robots/hindsight.py, goal-reaching envs only): 0 = off; H > 0 also
    # stores each transition with its goal replaced by a place its env reached within the next H steps
    hindsight_horizon: int = 0


def at_least(value, threshold: float) -> np.ndarray:
    """value (...) >= threshold up to the float32 rounding of an in-run mean (1e-5 relative): the
    program's 98 of 100 episodes is 98 x float32(0.01) = 0.97999996, and meets stop_success = 0.98."""
    return np.asarray(value, np.float64) >= threshold - 1e-5 * max(1.0, abs(threshold))


def at_least_in_run(value, threshold: float):
    """`at_least` on traced float32 values (...) -> (...) bool, inside a compiled program."""
    return value >= np.float32(threshold - 1e-5 * max(1.0, abs(threshold)))


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    seed: int = 0  # PRNG seed of the run
    num_envs: int = 64  # envs stepped in parallel (N)
    total_env_steps: int = 2_048_000  # env steps of the whole run, all envs together
    chunk_env_steps: int = 128_000  # env steps per compiled chunk (logging, checkpoint, eval)
    learning_starts: int = 10_000  # env steps before the first gradient update
    train_every: int = 1  # iterations (N env steps each) between update rounds
    updates_per_train: int = 1  # gradient updates per round
    eval_envs: int = 10  # parallel greedy evaluation envs after each chunk
    eval_episodes: int = 10  # consecutive greedy episodes per evaluation env
    stop_success: float = 0.0  # stop after a chunk whose greedy success is at least this; 0 never
    stop_return: float = -math.inf  # ... or whose greedy mean return is at least this; -inf never
    keep_best: bool = False  # policy.npz: the chunk with the best greedy check (success, then return), not the last
    shard_envs: bool = False  # lay the N envs over all devices (num_envs a multiple of the device count)
    policy_history: bool = False  # also keep every chunk's policy: policies/chunk_K.npz (figures through training)
    train_window: int = 100  # K: training-window success is the share of the last K training episodes that succeeded
    stop_train_success: float = 0.0  # ... or stop after a chunk whose training window reached this; 0 never

    def reached_stop(self, eval_success_rate: float, eval_mean_return: float,
                     train_window_peak: float = -math.inf) -> bool:
        """Whether a chunk meets a stop criterion (any of those set): its greedy evaluation, or
        the peak of its full training windows; compared as `at_least` does."""
        by_success = self.stop_success > 0 and bool(at_least(eval_success_rate, self.stop_success))
        by_return = self.stop_return > -math.inf and bool(at_least(eval_mean_return, self.stop_return))
        by_window = self.stop_train_success > 0 and bool(at_least(train_window_peak, self.stop_train_success))
        return by_success or by_return or by_window

    @property
    def has_stop(self) -> bool:
        return self.stop_success > 0 or self.stop_return > -math.inf or self.stop_train_success > 0

    @property
    def iterations(self) -> int:
        return self.total_env_steps // self.num_envs

    @property
    def chunk_iterations(self) -> int:
        return self.chunk_env_steps // self.num_envs

    @property
    def num_chunks(self) -> int:
        return self.total_env_steps // self.chunk_env_steps


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    episodes: int = 100  # greedy episodes in all (consecutive per env, state carried over, as in seeds/000)
    envs: int = 1  # envs sharing them, episodes / envs each; > 1 only where nothing carries over
    seed_offset: int = 1000  # evaluation seed = train.seed + this, so it differs from training's


@dataclasses.dataclass(frozen=True)
class ImitationConfig:
    steps: int = 0  # gradient steps of imitation pre-training before Q-learning (DQN only); 0 = off
    rollout_steps: int = 1_000  # iterations of the env's teacher in train.num_envs envs, the demonstrations
    batch_size: int = 256  # demonstration (obs, action) pairs per gradient step
    lr: float = 1e-3  # Adam learning rate of the pre-training
    margin_weight: float = 0.0  # weight of DQfD's large-margin loss toward the teacher in Q-learning; 0 = off
    margin: float = 0.05  # the Q lead that loss asks of the teacher's action over every other action


@dataclasses.dataclass(frozen=True)
class Config:
    env: EnvConfig = EnvConfig()
    agent: AgentConfig = AgentConfig()
    explore: ExploreConfig = ExploreConfig()
    replay: ReplayConfig = ReplayConfig()
    train: TrainConfig = TrainConfig()
    eval: EvalConfig = EvalConfig()
    imitation: ImitationConfig = ImitationConfig()

    @property
    def env_params(self) -> dict:
        return dict(self.env.params)


# What each choice-valued field allows.
CHOICES = {
    "agent.algo": ("dqn", "ddpg", "td3", "d4pg"),
    "agent.loss": ("huber", "mse"),
    "agent.target_update": ("hard", "soft"),
    "explore.noise": ("gaussian", "ou", "sinusoid"),
    "replay.kind": ("uniform", "two_bucket", "prioritized"),
}


def _toml_text(value: Any) -> str:
    """A value as the user wrote it in TOML or --set: true / false for booleans, else its repr."""
    return str(value).lower() if isinstance(value, bool) else repr(value)


def _range_errors(cfg: Config) -> list[str]:
    """Messages for values of the right type but out of range."""
    a, e, r, t, im = cfg.agent, cfg.explore, cfg.replay, cfg.train, cfg.imitation
    checks = [
        ("agent.hidden", len(a.hidden) >= 1 and all(h >= 1 for h in a.hidden), "a list of positive widths"),
        ("agent.huber_delta", a.huber_delta > 0, "> 0"),
        ("agent.advantage_alpha", 0 <= a.advantage_alpha < 1, "in [0, 1) (0 = off)"),
        ("agent.advantage_alpha", a.advantage_alpha == 0 or not a.distributional,
         "0 with agent.distributional (the gap is a scalar-Q correction)"),
        ("agent.dueling", not a.dueling or a.algo == "dqn", 'false unless agent.algo = "dqn" (a Q-network head)'),
        ("agent.dueling", not (a.dueling and a.distributional), "false with agent.distributional (scalar Q only)"),
        ("agent.dueling", not (a.dueling and a.obs_features), "false when agent.obs_features is set"),
        ("agent.action_mask", not a.action_mask or a.algo == "dqn",
         'false unless agent.algo = "dqn" (a mask over discrete actions)'),
        ("agent.action_mask", not (a.action_mask and a.obs_features),
         "false when agent.obs_features is set (the mask reads the whole observation)"),
        ("agent.shaping", a.shaping >= 0, ">= 0 (0 = off)"),
        ("agent.shaping", a.shaping == 0 or r.n_step == 1, "0 when replay.n_step > 1 (shaping one-step transitions)"),
        ("agent.shaping", a.shaping == 0 or a.obs_features == 0,
         "0 when agent.obs_features is set (the potential may read the hidden features)"),
        ("agent.lr", a.lr > 0, "> 0"),
        ("agent.gamma", 0 <= a.gamma <= 1, "in [0, 1]"),
        ("agent.max_grad_norm", a.max_grad_norm >= 0, ">= 0 (0 = no clipping)"),
        ("agent.target_period", a.target_period >= 1, ">= 1"),
        ("agent.tau", 0 < a.tau <= 1, "in (0, 1]"),
        ("agent.num_atoms", a.num_atoms >= 2, ">= 2"),
        ("agent.v_max", a.v_max > a.v_min, f"> agent.v_min ({a.v_min})"),
        ("agent.actor_lr", a.actor_lr > 0, "> 0"),
        ("agent.actor_preact_l2", a.actor_preact_l2 >= 0, ">= 0 (0 = off)"),
        ("agent.policy_delay", a.policy_delay >= 1, ">= 1"),
        ("agent.target_noise", a.target_noise >= 0, ">= 0"),
        ("agent.target_noise_clip", a.target_noise_clip >= 0, ">= 0"),
        ("agent.critic_action_layer", a.critic_action_layer in (0, 1), "0 or 1"),
        ("agent.actor_hidden", all(h >= 1 for h in a.actor_hidden), "a list of positive widths (empty: agent.hidden)"),
        ("agent.critic_hidden", all(h >= 1 for h in a.critic_hidden),
         "a list of positive widths (empty: agent.hidden)"),
        ("agent.actor_branch_layer", 0 <= a.actor_branch_layer <= len(a.actor_widths),
         f"in [0, {len(a.actor_widths)}] (0 = no branching; at most the actor's {len(a.actor_widths)} hidden layers)"),
        ("explore.noise_std", e.noise_std >= 0, ">= 0"),
        ("explore.ou_theta", 0 < e.ou_theta <= 1, "in (0, 1]"),
        ("explore.noise", e.noise not in ("ou", "sinusoid") or a.algo != "dqn",
         '"gaussian" with agent.algo = "dqn" (DQN explores by epsilon)'),
        ("explore.sinusoid_dt", e.sinusoid_dt > 0, "> 0 (seconds per env step)"),
        ("explore.sinusoid_p_min", 0 <= e.sinusoid_p_min <= 1, "in [0, 1]"),
        ("explore.sinusoid_decay_episodes", e.sinusoid_decay_episodes >= 1, ">= 1"),
        ("explore.eps_start", 0 <= e.eps_start <= 1, "in [0, 1]"),
        ("explore.eps_end", 0 <= e.eps_end <= 1, "in [0, 1]"),
        ("explore.eps_decay_steps", e.eps_decay_steps >= 0, ">= 0"),
        ("replay.batch_size", r.batch_size >= 2, ">= 2"),
        ("replay.capacity", r.capacity >= r.batch_size, f">= replay.batch_size ({r.batch_size})"),
        ("replay.win_capacity", r.win_capacity >= 1, ">= 1"),
        ("replay.n_step", r.n_step >= 1, ">= 1"),
        ("replay.alpha", r.alpha >= 0, ">= 0"),
        ("replay.beta_start", 0 <= r.beta_start <= 1, "in [0, 1]"),
        ("replay.beta_steps", r.beta_steps >= 0, ">= 0 (0 = the whole run)"),
        ("replay.priority_eps", r.priority_eps > 0, "> 0"),
        ("replay.hindsight_horizon", r.hindsight_horizon >= 0, ">= 0 (0 = off)"),
        ("replay.hindsight_horizon", r.hindsight_horizon == 0 or r.n_step == 1,
         "0 when replay.n_step > 1 (relabelling works on one-step transitions)"),
        ("replay.hindsight_horizon", r.hindsight_horizon == 0 or a.obs_features == 0,
         "0 when agent.obs_features is set (the goal may sit in the hidden features)"),
        ("train.num_envs", t.num_envs >= 1, ">= 1"),
        ("train.chunk_env_steps", t.num_envs >= 1 and t.chunk_env_steps >= t.num_envs
         and t.chunk_env_steps % t.num_envs == 0,
         f"a positive multiple of train.num_envs ({t.num_envs})"),
        ("train.total_env_steps", t.chunk_env_steps >= 1 and t.total_env_steps >= t.chunk_env_steps
         and t.total_env_steps % t.chunk_env_steps == 0,
         f"a positive multiple of train.chunk_env_steps ({t.chunk_env_steps})"),
        ("train.learning_starts", t.learning_starts >= 0, ">= 0"),
        ("train.train_every", t.train_every >= 1, ">= 1"),
        ("train.updates_per_train", t.updates_per_train >= 1, ">= 1"),
        ("train.eval_envs", t.eval_envs >= 1, ">= 1"),
        ("train.eval_episodes", t.eval_episodes >= 1, ">= 1"),
        ("train.stop_success", 0 <= t.stop_success <= 1, "in [0, 1]"),
        ("train.train_window", t.train_window >= 1, ">= 1"),
        ("train.stop_train_success", 0 <= t.stop_train_success <= 1, "in [0, 1] (0 = never)"),
        ("train.stop_return", not math.isnan(t.stop_return) and t.stop_return < math.inf, "a number or -inf"),
        ("eval.episodes", cfg.eval.episodes >= 1, ">= 1"),
        ("agent.obs_features", a.obs_features >= 0, ">= 0 (0 = all of the observation)"),
        ("imitation.steps", im.steps >= 0, ">= 0 (0 = off)"),
        ("imitation.steps", im.steps == 0 or a.obs_features == 0,
         "0 when agent.obs_features is set (imitation would train the hidden features' weights)"),
        ("imitation.steps", im.steps == 0 or a.algo == "dqn", '0 unless agent.algo = "dqn" (imitation fits Q-values)'),
        ("imitation.rollout_steps", im.rollout_steps >= 1, ">= 1"),
        ("imitation.batch_size", 1 <= im.batch_size <= im.rollout_steps * t.num_envs,
         f"in [1, imitation.rollout_steps * train.num_envs] ({im.rollout_steps * t.num_envs})"),
        ("imitation.lr", im.lr > 0, "> 0"),
        ("imitation.margin_weight", im.margin_weight >= 0, ">= 0 (0 = off)"),
        ("imitation.margin_weight", im.margin_weight == 0 or a.algo == "dqn",
         '0 unless agent.algo = "dqn" (the loss ranks Q-values of discrete actions)'),
        ("imitation.margin_weight", im.margin_weight == 0 or a.obs_features == 0,
         "0 when agent.obs_features is set (the teacher reads the whole observation)"),
        ("imitation.margin", im.margin > 0, "> 0"),
        ("eval.envs", cfg.eval.envs >= 1 and cfg.eval.episodes % cfg.eval.envs == 0,
         f"a divisor of eval.episodes ({cfg.eval.episodes})"),
    ]
    checks += [(name, abs(_value_of(cfg, name)) <= limit, allowed) for name, limit, allowed in _int_limits(cfg)]
    errors = [f"{name} = {_toml_text(_value_of(cfg, name))}: must be {allowed}"
              for name, ok, allowed in checks if not ok]
    for name, allowed in CHOICES.items():
        value = _value_of(cfg, name)
        if value not in allowed:
            errors.append(f"{name} = {value!r}: must be one of {', '.join(map(repr, allowed))}")
    return errors


# Counts meet int32 counters and shapes in the programs; seeds are 64-bit (`jax.random.key`).
INT32_MAX = 2**31 - 1
SEED_MAX = 2**63 - 1


def _int_limits(cfg: Config) -> list[tuple[str, int, str]]:
    """(field, largest magnitude, allowed text) for every integer field of the config."""
    out = []
    for section in dataclasses.fields(cfg):
        hints = typing.get_type_hints(type(getattr(cfg, section.name)))
        for field in dataclasses.fields(getattr(cfg, section.name)):
            if hints[field.name] is not int:
                continue
            name = f"{section.name}.{field.name}"
            if name == "train.seed":
                out.append((name, SEED_MAX - cfg.eval.seed_offset if cfg.eval.seed_offset > 0 else SEED_MAX,
                            f"at most {SEED_MAX} with eval.seed_offset added"))
            elif name == "eval.seed_offset":
                out.append((name, SEED_MAX, f"at most {SEED_MAX} in magnitude"))
            else:
                out.append((name, INT32_MAX, f"at most {INT32_MAX} (an int32 count)"))
    return out


def _value_of(cfg: Config, dotted: str) -> Any:
    section, field = dotted.split(".")
    return getattr(getattr(cfg, section), field)


def _coerce(value: Any, annotation: Any, name: str) -> Any:
    """Check a TOML value against a field's type; ints are accepted for floats, lists for tuples."""
    if annotation is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{name} = {value!r}: must be true or false")
        return value
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{name} = {value!r}: must be an integer")
        return value
    if annotation is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{name} = {value!r}: must be a number")
        return float(value)
    if annotation is str:
        if not isinstance(value, str):
            raise ConfigError(f"{name} = {value!r}: must be a string")
        return value
    if annotation is tuple:
        if name == "env.params":
            if not isinstance(value, (dict, tuple)):
                raise ConfigError(f"{name}: must be a table of env settings")
            return tuple(sorted(dict(value).items()))
        is_int = lambda v: isinstance(v, int) and not isinstance(v, bool)  # noqa: E731
        if not isinstance(value, (list, tuple)) or not all(is_int(v) for v in value):
            raise ConfigError(f"{name} = {value!r}: must be a list of integers")
        return tuple(value)
    raise TypeError(f"unsupported config annotation {annotation!r} for {name}")


def _section_from_dict(cls: type, table: Any, section: str):
    if not isinstance(table, dict):
        raise ConfigError(f"{section}: must be a table")
    hints = typing.get_type_hints(cls)
    known = {f.name for f in dataclasses.fields(cls)}
    for key in table:
        if key not in known:
            raise ConfigError(f"{section}.{key}: unknown field; {section} has {', '.join(sorted(known))}")
    values = {k: _coerce(v, hints[k], f"{section}.{k}") for k, v in table.items()}
    return cls(**values)


def from_dict(raw: dict) -> Config:
    """A validated `Config` from a nested dict (as parsed from TOML)."""
    hints = typing.get_type_hints(Config)
    for key in raw:
        if key not in hints:
            raise ConfigError(f"{key}: unknown section; sections are {', '.join(hints)}")
    cfg = Config(**{k: _section_from_dict(hints[k], v, k) for k, v in raw.items()})
    errors = _range_errors(cfg)
    if errors:
        raise ConfigError(errors[0])
    return cfg


def to_dict(cfg: Config) -> dict:
    """Nested plain dict of a config (tuples as lists, env params as a table)."""
    out = {}
    for section in dataclasses.fields(cfg):
        values = dataclasses.asdict(getattr(cfg, section.name))
        out[section.name] = {
            k: (dict(v) if (section.name, k) == ("env", "params") else list(v) if isinstance(v, tuple) else v)
            for k, v in values.items()
        }
    return out


def parse_override(text: str) -> tuple[str, str, Any]:
    """'section.field=value' -> (section, field, value); the value is read as TOML, else a string.

    `env.params.NAME=value` sets one env setting.
    """
    if "=" not in text:
        raise ConfigError(f"--set {text!r}: expected section.field=value")
    dotted, raw = text.split("=", 1)
    parts = dotted.strip().split(".")
    if len(parts) not in (2, 3) or (len(parts) == 3 and parts[:2] != ["env", "params"]):
        raise ConfigError(f"--set {text!r}: expected section.field=value (or env.params.NAME=value)")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()  # a bare word is a string; spaces around "=" are not part of it
    return parts[0], ".".join(parts[1:]), value


def load(path: str | Path | None = None, overrides: typing.Sequence[str] = ()) -> Config:
    """Read a TOML experiment file (or the defaults if None) and apply `--set` overrides."""
    raw: dict = {}
    if path is not None:
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"config file {str(path)!r} does not exist")
        try:
            raw = tomllib.loads(path.read_text(encoding="utf-8"))
        except tomllib.TOMLDecodeError as err:
            raise ConfigError(f"{path}: not valid TOML ({err})") from None
    for text in overrides:
        section, field, value = parse_override(text)
        table = raw.setdefault(section, {})
        if not isinstance(table, dict):
            raise ConfigError(f"{section}: must be a table")
        if field.startswith("params."):
            params = table.setdefault("params", {})
            if not isinstance(params, dict):
                raise ConfigError(f"{section}.params: must be a table of env settings")
            params[field.split(".", 1)[1]] = value
        else:
            table[field] = value
    return from_dict(raw)


def replace(cfg: Config, **sections: dict) -> Config:
    """A copy of `cfg` with fields of sections changed, validated: replace(cfg, train={'seed': 3})."""
    raw = to_dict(cfg)
    for section, values in sections.items():
        raw.setdefault(section, {}).update(values)
    return from_dict(raw)


