"""Experiment configuration: frozen dataclasses, TOML loading, `--set a.b=value` overrides, validation.

One TOML file per experiment, with the sections below; anything not given takes its default.
Every error names the field and what is allowed (`ConfigError`).

Each field is declared once, in its section's dataclass (`field`): the annotation is its type, then
its default, its single-field range (a `Check`) and whether a sweep may vary it inside one program
(`traced`). The range checks (`_range_errors`), the choices (`CHOICES`) and the traced fields each
agent reads (`traced_fields`, the agents' `HParams`) are derived from these declarations; only the
ranges that involve two fields are written out (`_cross_field_checks`). The agent options are split
by agent: `[agent]` is read by every agent, `[dqn]` by the DQN family, `[ddpg]` by the DDPG family.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np


class ConfigError(ValueError):
    """A config value is unknown, of the wrong type or out of range; the message names the field."""


@dataclasses.dataclass(frozen=True)
class Check:
    """A single-field range: `ok(value) -> bool`, and what the message says is allowed when it is not."""

    ok: Callable[[Any], bool]
    allowed: str
    choices: tuple = ()  # a choice-valued field's choices (`one_of`)


def _num(x: float) -> str:
    return repr(x) if isinstance(x, float) and not x.is_integer() else str(int(x))


def above(low: float, note: str = "") -> Check:
    return Check(lambda v: v > low, f"> {_num(low)}{note}")


def at_least_value(low: float, note: str = "") -> Check:
    return Check(lambda v: v >= low, f">= {_num(low)}{note}")


def within(low: float, high: float, brackets: str = "[]", note: str = "") -> Check:
    """low <= v <= high, the ends open or closed as `brackets` writes them ("[]", "[)", "(]")."""
    lo_ok = (lambda v: v >= low) if brackets[0] == "[" else (lambda v: v > low)
    hi_ok = (lambda v: v <= high) if brackets[1] == "]" else (lambda v: v < high)
    return Check(lambda v: lo_ok(v) and hi_ok(v), f"in {brackets[0]}{_num(low)}, {_num(high)}{brackets[1]}{note}")


def one_of(*choices: str) -> Check:
    return Check(lambda v: v in choices, "one of " + ", ".join(map(repr, choices)), choices)


def widths(empty: str | None = None) -> Check:
    """A tuple of positive layer widths; `empty`: what an empty one means (None: it must not be)."""
    if empty is None:
        return Check(lambda v: len(v) >= 1 and all(h >= 1 for h in v), "a list of positive widths")
    return Check(lambda v: all(h >= 1 for h in v), f"a list of positive widths (empty: {empty})")


DQN_ALGOS = ("dqn",)
DDPG_ALGOS = ("ddpg", "td3", "d4pg")


def field(default: Any, check: Check | None = None, *, traced: bool = False, algos: tuple | None = None) -> Any:
    """A config field, declared once: its default (the type is the annotation), its single-field
    range `check` (`_range_errors` reports "section.name = value: must be <check.allowed>"), and
    whether a sweep may vary it inside one program (`traced`: the agents read it as a () float32 of
    their hyper-parameters, `traced_fields`). `algos`: the algorithms that read it, where its
    section is read by more than one (default: those of its section, `SECTION_ALGOS`)."""
    return dataclasses.field(default=default, metadata={"check": check, "traced": traced, "algos": algos})


# The env section's tables of env settings, stored as sorted (name, value) pairs.
ENV_TABLES = ("env.params", "env.check_params")


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    name: str = "panda_reach"  # registry name, see envs_mjx.make
    params: tuple = ()  # env setting overrides as (name, value) pairs; TOML: a table [env.params]
    check_params: tuple = ()  # settings over `params` for the in-run greedy check only (a validation
    #   set apart from the training one, e.g. another curve bank); TOML: a table [env.check_params]


@dataclasses.dataclass(frozen=True)
class AgentConfig:
    """What every agent reads."""

    algo: str = field("dqn", one_of("dqn", *DDPG_ALGOS))  # "dqn" (discrete actions), "ddpg", "td3" or "d4pg"
    #   (continuous actions)
    hidden: tuple = field((64, 64, 64), widths())  # hidden layer widths
    layer_norm: bool = False  # layer norm after each hidden affine
    loss: str = field("huber", one_of("huber", "mse"))  # "huber" or "mse" on the TD error (DQN)
    huber_delta: float = field(1.0, above(0))  # Huber transition point, in reward units
    lr: float = field(1e-3, above(0), traced=True)  # Adam learning rate (DDPG family: the critic's)
    gamma: float = field(0.99, within(0, 1), traced=True)  # discount per env step
    max_grad_norm: float = field(10.0, at_least_value(0, " (0 = no clipping)"))  # global-norm gradient clip;
    #   0 turns clipping off
    target_update: str = field("hard", one_of("hard", "soft"))  # "hard" (copy every target_period updates)
    #   or "soft" (Polyak)
    target_period: int = field(500, at_least_value(1))  # gradient updates between hard target copies
    tau: float = field(0.005, within(0, 1, "(]"), traced=True)  # Polyak factor per update for soft target updates
    obs_features: int = field(0, at_least_value(0, " (0 = all of the observation)"), traced=True)  # the learner
    #   reads only the first k observation features (0 = all): the networks' weights on the rest start
    #   at 0 and stay there, so a sweep may vary k in one program (seeds/002 Table 3: 36 + 2n features
    #   for n points)
    num_atoms: int = field(51, at_least_value(2))  # C51 / D4PG support size
    v_min: float = -10.0  # C51 / D4PG support, lowest return
    v_max: float = 10.0  # C51 / D4PG support, highest return


@dataclasses.dataclass(frozen=True)
class DQNConfig:
    """What the DQN family (agent.algo = "dqn") reads."""

    double: bool = True  # Double DQN target (online argmax, target value) instead of max
    dueling: bool = False  # value and advantage streams, Q = V + A - mean(A) (Wang et al. 2016); each
    #   stream has its own last hidden layer of width agent.hidden[-1]
    distributional: bool = False  # C51: a categorical return distribution per action (Bellemare et al. 2017)
    advantage_alpha: float = field(0.0, within(0, 1, "[)", " (0 = off)"))  # advantage learning (Bellemare
    #   et al. 2016): the target minus alpha (max_b Q(s, b) - Q(s, a)) of the target net; 0 = off
    action_mask: bool = False  # choose only among the actions the env's action_mask(obs) allows
    #   (greedy, exploring and bootstrap actions); the env must have one


@dataclasses.dataclass(frozen=True)
class DDPGConfig:
    """What the DDPG family (agent.algo = "ddpg", "td3", "d4pg") reads."""

    actor_lr: float = field(1e-3, above(0), traced=True)  # the actor's Adam learning rate
    actor_preact_l2: float = field(0.0, at_least_value(0, " (0 = off)"), traced=True)  # weight of the mean
    #   squared pre-tanh output in the actor's loss, which keeps tanh off its bounds, where its gradient
    #   vanishes (0 = off)
    policy_delay: int = field(2, at_least_value(1))  # TD3: critic updates per actor update
    target_noise: float = field(0.2, at_least_value(0), traced=True)  # TD3: target-action noise std, in
    #   action half-ranges
    target_noise_clip: float = field(0.5, at_least_value(0), traced=True)  # TD3: clip of that noise, in
    #   action half-ranges
    critic_action_layer: int = field(0, Check(lambda v: v in (0, 1), "0 or 1"))  # 0 = action at the
    #   critic's input, 1 = after its first hidden layer
    actor_hidden: tuple = field((), widths("agent.hidden"))  # the actor's hidden widths; () = agent.hidden
    critic_hidden: tuple = field((), widths("agent.hidden"))  # the critic's hidden widths; () = agent.hidden
    actor_branch_layer: int = 0  # 0 = one actor MLP; k >= 1 = the first k hidden layers shared, then per
    #   action dim its own remaining layers and scalar output (seeds/002 Fig. 6: 3)
    actor_layer_norm: bool = False  # layer norm in the actor's hidden layers also when agent.layer_norm
    #   (both networks) is off (seeds/002: the actor only)

    def actor_widths(self, agent: AgentConfig) -> tuple:
        """The actor's hidden widths: `actor_hidden`, or `agent.hidden` when that is empty."""
        return self.actor_hidden or agent.hidden

    def critic_widths(self, agent: AgentConfig) -> tuple:
        """The critic's hidden widths: `critic_hidden`, or `agent.hidden` when that is empty."""
        return self.critic_hidden or agent.hidden


@dataclasses.dataclass(frozen=True)
class ExploreConfig:
    eps_start: float = field(1.0, within(0, 1), traced=True, algos=DQN_ALGOS)  # epsilon at the first env step
    eps_end: float = field(0.05, within(0, 1), traced=True, algos=DQN_ALGOS)  # epsilon after the decay
    eps_decay_steps: int = field(1_000_000, at_least_value(0), traced=True, algos=DQN_ALGOS)  # env steps (all
    #   envs together) over which epsilon falls
    noise_std: float = field(0.1, at_least_value(0), traced=True, algos=DDPG_ALGOS)  # DDPG family: the noise's
    #   per-step std (OU: its sigma; sinusoid: a factor on the paper's noise, 1 = seeds/002), in action
    #   half-ranges
    noise: str = field("gaussian", one_of("gaussian", "ou", "sinusoid"))  # DDPG family: "gaussian"
    #   (independent per step), "ou" (Ornstein-Uhlenbeck) or "sinusoid" (seeds/002 eqs. 3.1-3.5: a
    #   sinusoid drawn per episode, plus Gaussian)
    ou_theta: float = field(0.15, within(0, 1, "(]"))  # OU: mean reversion per env step (Lillicrap et al. 2016:
    #   0.15)
    sinusoid_dt: float = field(0.05, above(0, " (seconds per env step)"))  # sinusoid: seconds per env step,
    #   the t of eq. 3.1 (t = steps in the episode * dt)
    sinusoid_p_min: float = field(0.25, within(0, 1))  # sinusoid: the probability p(n) that an episode is
    #   noisy, after the decay
    sinusoid_decay_episodes: int = field(4000, at_least_value(1))  # sinusoid: episodes (all envs) over which
    #   p(n) falls from 1 to p_min. Eq. 3.5 as printed, p = -18.75e-5 n + 1 for n < 1500 and 0.25 after,
    #   is inconsistent (the line is at 0.72 at n = 1500 and reaches 0.25 at n = 4000); the default
    #   keeps the slope.


@dataclasses.dataclass(frozen=True)
class ReplayConfig:
    kind: str = field("two_bucket", one_of("uniform", "two_bucket", "prioritized"))  # "uniform", "two_bucket"
    #   (win/lose, seeds/000 section II) or "prioritized"
    capacity: int = 200_000  # transitions kept (the "lose" bucket for two_bucket)
    win_capacity: int = field(50_000, at_least_value(1))  # transitions kept in the "win" bucket
    batch_size: int = field(256, at_least_value(2))  # transitions per gradient update
    n_step: int = field(1, at_least_value(1))  # n-step returns (1: the one-step target of DQN)
    alpha: float = field(0.6, at_least_value(0))  # prioritized: priority exponent (0 = uniform)
    beta_start: float = field(0.4, within(0, 1))  # prioritized: importance-weight exponent at step 0, annealed
    #   linearly to 1
    beta_steps: int = field(0, at_least_value(0, " (0 = the whole run)"))  # prioritized: env steps over which
    #   beta reaches 1; 0 = the whole run
    priority_eps: float = field(1e-6, above(0))  # prioritized: added to |TD error| so no priority is zero
    # Hindsight relabelling (jaxrl_robots/hindsight.py, goal-reaching envs only): 0 = off; H > 0 also
    # stores each transition with its goal replaced by a place its env reached within the next H steps
    hindsight_horizon: int = field(0, at_least_value(0, " (0 = off)"))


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
    num_envs: int = field(64, at_least_value(1))  # envs stepped in parallel (N)
    total_env_steps: int = 2_048_000  # env steps of the whole run, all envs together
    chunk_env_steps: int = 128_000  # env steps per compiled chunk (logging, checkpoint, eval)
    learning_starts: int = field(10_000, at_least_value(0))  # env steps before the first gradient update
    train_every: int = field(1, at_least_value(1))  # iterations (N env steps each) between update rounds
    updates_per_train: int = field(1, at_least_value(1))  # gradient updates per round
    eval_envs: int = field(10, at_least_value(1))  # parallel greedy evaluation envs after each chunk
    eval_episodes: int = field(10, at_least_value(1))  # consecutive greedy episodes per evaluation env
    stop_success: float = field(0.0, within(0, 1))  # stop after a chunk whose greedy success is at least this;
    #   0 never
    stop_return: float = field(-math.inf, Check(lambda v: not math.isnan(v) and v < math.inf, "a number or -inf"))
    #   ... or stop after a chunk whose greedy mean return is at least this; -inf never
    keep_best: bool = False  # policy.npz: the chunk with the best greedy check (success, then return), not the last
    shard_envs: bool = False  # lay the N envs over all devices (num_envs a multiple of the device count)
    policy_history: bool = False  # also keep every chunk's policy: policies/chunk_K.npz (figures through training)
    train_window: int = field(100, at_least_value(1))  # K: training-window success is the share of the last K
    #   training episodes that succeeded
    stop_train_success: float = field(0.0, within(0, 1, "[]", " (0 = never)"))  # ... or stop after a chunk
    #   whose training window reached this; 0 never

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
    episodes: int = field(100, at_least_value(1))  # greedy episodes in all (consecutive per env, state carried
    #   over, as in seeds/000)
    envs: int = 1  # envs sharing them, episodes / envs each; > 1 only where nothing carries over
    seed_offset: int = 1000  # evaluation seed = train.seed + this, so it differs from training's


@dataclasses.dataclass(frozen=True)
class ImitationConfig:
    steps: int = field(0, at_least_value(0, " (0 = off)"))  # gradient steps of imitation pre-training before
    #   Q-learning (DQN only); 0 = off
    rollout_steps: int = field(1_000, at_least_value(1))  # iterations of the env's teacher in train.num_envs
    #   envs, the demonstrations
    batch_size: int = 256  # demonstration (obs, action) pairs per gradient step
    lr: float = field(1e-3, above(0))  # Adam learning rate of the pre-training
    margin_weight: float = field(0.0, at_least_value(0, " (0 = off)"))  # weight of DQfD's large-margin loss
    #   toward the teacher in Q-learning; 0 = off
    margin: float = field(0.05, above(0))  # the Q lead that loss asks of the teacher's action over every other


@dataclasses.dataclass(frozen=True)
class Config:
    env: EnvConfig = EnvConfig()
    agent: AgentConfig = AgentConfig()
    dqn: DQNConfig = DQNConfig()
    ddpg: DDPGConfig = DDPGConfig()
    explore: ExploreConfig = ExploreConfig()
    replay: ReplayConfig = ReplayConfig()
    train: TrainConfig = TrainConfig()
    eval: EvalConfig = EvalConfig()
    imitation: ImitationConfig = ImitationConfig()

    @property
    def env_params(self) -> dict:
        return dict(self.env.params)

    @property
    def check_env_params(self) -> dict:
        """The in-run check's env settings: `env.params` with `env.check_params` over them."""
        return {**dict(self.env.params), **dict(self.env.check_params)}


# The algorithms that read each agent-specific section (`traced_fields`, the sweep's per-algo fields).
SECTION_ALGOS = {"dqn": DQN_ALGOS, "ddpg": DDPG_ALGOS}


def _section_fields(cls: type = Config):
    """(section name, section class, dataclasses.Field) for every field of every section."""
    hints = typing.get_type_hints(cls)
    for section in dataclasses.fields(cls):
        for f in dataclasses.fields(hints[section.name]):
            yield section.name, hints[section.name], f


# What each choice-valued field allows (its `one_of` check).
CHOICES = {f"{section}.{f.name}": f.metadata["check"].choices for section, _, f in _section_fields()
           if f.metadata.get("check") is not None and f.metadata["check"].choices}

# Where each field of an agent-specific section was declared before that section: written there, it
# is refused with a message naming its section.
MOVED = {f"agent.{f.name}": f"{section}.{f.name}" for section, _, f in _section_fields() if section in SECTION_ALGOS}


def traced_fields(algo: str) -> dict[str, str]:
    """Config field -> hyper-parameter name for the fields that agent `algo` reads as traced arrays
    (the fields a sweep may vary in one program), in declaration order."""
    out = {}
    for section, _, f in _section_fields():
        algos = f.metadata.get("algos") or SECTION_ALGOS.get(section)
        if f.metadata.get("traced") and (algos is None or algo in algos):
            out[f"{section}.{f.name}"] = f.name
    assert len(set(out.values())) == len(out), f"two traced fields share a name: {out}"
    return out


def _toml_text(value: Any) -> str:
    """A value as the user wrote it in TOML or --set: true / false for booleans, else its repr."""
    return str(value).lower() if isinstance(value, bool) else repr(value)


def _cross_field_checks(cfg: Config) -> list[tuple[str, bool, str]]:
    """(field, ok, allowed) for the ranges that depend on more than the field itself."""
    a, d, p, e, r, t, im = cfg.agent, cfg.dqn, cfg.ddpg, cfg.explore, cfg.replay, cfg.train, cfg.imitation
    actor_widths = p.actor_widths(a)
    return [
        ("dqn.advantage_alpha", d.advantage_alpha == 0 or not d.distributional,
         "0 with dqn.distributional (the gap is a scalar-Q correction)"),
        ("dqn.dueling", not d.dueling or a.algo == "dqn", 'false unless agent.algo = "dqn" (a Q-network head)'),
        ("dqn.dueling", not (d.dueling and d.distributional), "false with dqn.distributional (scalar Q only)"),
        ("dqn.dueling", not (d.dueling and a.obs_features), "false when agent.obs_features is set"),
        ("dqn.action_mask", not d.action_mask or a.algo == "dqn",
         'false unless agent.algo = "dqn" (a mask over discrete actions)'),
        ("dqn.action_mask", not (d.action_mask and a.obs_features),
         "false when agent.obs_features is set (the mask reads the whole observation)"),
        ("agent.v_max", a.v_max > a.v_min, f"> agent.v_min ({a.v_min})"),
        ("ddpg.actor_branch_layer", 0 <= p.actor_branch_layer <= len(actor_widths),
         f"in [0, {len(actor_widths)}] (0 = no branching; at most the actor's {len(actor_widths)} hidden layers)"),
        ("explore.noise", e.noise not in ("ou", "sinusoid") or a.algo != "dqn",
         '"gaussian" with agent.algo = "dqn" (DQN explores by epsilon)'),
        ("replay.capacity", r.capacity >= r.batch_size, f">= replay.batch_size ({r.batch_size})"),
        ("replay.hindsight_horizon", r.hindsight_horizon == 0 or r.n_step == 1,
         "0 when replay.n_step > 1 (relabelling works on one-step transitions)"),
        ("replay.hindsight_horizon", r.hindsight_horizon == 0 or a.obs_features == 0,
         "0 when agent.obs_features is set (the goal may sit in the hidden features)"),
        ("train.chunk_env_steps", t.num_envs >= 1 and t.chunk_env_steps >= t.num_envs
         and t.chunk_env_steps % t.num_envs == 0,
         f"a positive multiple of train.num_envs ({t.num_envs})"),
        ("train.total_env_steps", t.chunk_env_steps >= 1 and t.total_env_steps >= t.chunk_env_steps
         and t.total_env_steps % t.chunk_env_steps == 0,
         f"a positive multiple of train.chunk_env_steps ({t.chunk_env_steps})"),
        ("imitation.steps", im.steps == 0 or a.obs_features == 0,
         "0 when agent.obs_features is set (imitation would train the hidden features' weights)"),
        ("imitation.steps", im.steps == 0 or a.algo == "dqn", '0 unless agent.algo = "dqn" (imitation fits Q-values)'),
        ("imitation.batch_size", 1 <= im.batch_size <= im.rollout_steps * t.num_envs,
         f"in [1, imitation.rollout_steps * train.num_envs] ({im.rollout_steps * t.num_envs})"),
        ("imitation.margin_weight", im.margin_weight == 0 or a.algo == "dqn",
         '0 unless agent.algo = "dqn" (the loss ranks Q-values of discrete actions)'),
        ("imitation.margin_weight", im.margin_weight == 0 or a.obs_features == 0,
         "0 when agent.obs_features is set (the teacher reads the whole observation)"),
        ("eval.envs", cfg.eval.envs >= 1 and cfg.eval.episodes % cfg.eval.envs == 0,
         f"a divisor of eval.episodes ({cfg.eval.episodes})"),
    ]


def _range_errors(cfg: Config) -> list[str]:
    """Messages for values of the right type but out of range: each field's own `check`, then the
    cross-field checks, then the int32 / seed bounds of every integer field."""
    checks = []
    for section, _, f in _section_fields():
        check = f.metadata.get("check")
        if check is not None:
            name = f"{section}.{f.name}"
            checks.append((name, check.ok(_value_of(cfg, name)), check.allowed))
    checks += _cross_field_checks(cfg)
    checks += [(name, abs(_value_of(cfg, name)) <= limit, allowed) for name, limit, allowed in _int_limits(cfg)]
    return [f"{name} = {_toml_text(_value_of(cfg, name))}: must be {allowed}" for name, ok, allowed in checks if not ok]


# Counts meet int32 counters and shapes in the programs; seeds are 64-bit (`jax.random.key`).
INT32_MAX = 2**31 - 1
SEED_MAX = 2**63 - 1


def _int_limits(cfg: Config) -> list[tuple[str, int, str]]:
    """(field, largest magnitude, allowed text) for every integer field of the config."""
    out = []
    for section in dataclasses.fields(cfg):
        hints = typing.get_type_hints(type(getattr(cfg, section.name)))
        for f in dataclasses.fields(getattr(cfg, section.name)):
            if hints[f.name] is not int:
                continue
            name = f"{section.name}.{f.name}"
            if name == "train.seed":
                out.append((name, SEED_MAX - cfg.eval.seed_offset if cfg.eval.seed_offset > 0 else SEED_MAX,
                            f"at most {SEED_MAX} with eval.seed_offset added"))
            elif name == "eval.seed_offset":
                out.append((name, SEED_MAX, f"at most {SEED_MAX} in magnitude"))
            else:
                out.append((name, INT32_MAX, f"at most {INT32_MAX} (an int32 count)"))
    return out


def _value_of(cfg: Config, dotted: str) -> Any:
    section, name = dotted.split(".")
    return getattr(getattr(cfg, section), name)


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
        if name in ENV_TABLES:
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
        if f"{section}.{key}" in MOVED:
            raise ConfigError(f"{section}.{key}: moved to {MOVED[f'{section}.{key}']}")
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
            k: (dict(v) if f"{section.name}.{k}" in ENV_TABLES else list(v) if isinstance(v, tuple) else v)
            for k, v in values.items()
        }
    return out


def parse_override(text: str) -> tuple[str, str, Any]:
    """'section.field=value' -> (section, field, value); the value is read as TOML, else a string.

    `env.params.NAME=value` sets one env setting (`env.check_params.NAME=value` one of the check's).
    """
    if "=" not in text:
        raise ConfigError(f"--set {text!r}: expected section.field=value")
    dotted, raw = text.split("=", 1)
    parts = dotted.strip().split(".")
    if len(parts) not in (2, 3) or (len(parts) == 3 and ".".join(parts[:2]) not in ENV_TABLES):
        raise ConfigError(f"--set {text!r}: expected section.field=value (or env.params.NAME=value, "
                          "env.check_params.NAME=value)")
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
        if "." in field:  # env.params.NAME or env.check_params.NAME (parse_override)
            name, key = field.split(".", 1)
            params = table.setdefault(name, {})
            if not isinstance(params, dict):
                raise ConfigError(f"{section}.{name}: must be a table of env settings")
            params[key] = value
        else:
            table[field] = value
    return from_dict(raw)


def replace(cfg: Config, **sections: dict) -> Config:
    """A copy of `cfg` with fields of sections changed, validated: replace(cfg, train={'seed': 3})."""
    raw = to_dict(cfg)
    for section, values in sections.items():
        raw.setdefault(section, {}).update(values)
    return from_dict(raw)


