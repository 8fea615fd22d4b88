"""The learner learns probe envs with known answers, through the real `make_train` and `make_agent`.

Each probe is a small finite MDP (`TabularProbe`) whose optimal Q-values are known in closed form:

  one step      one state, 2 actions, reward 1, terminal:              Q*(s, a) = 1
  obs reward    obs +1 or -1 at random, 1 action, reward = obs, terminal: Q*(obs) = obs
  two steps     s0 -> s1 (reward 0) -> end (reward 1), 1 action:          Q*(s0) = gamma, Q*(s1) = 1
  corridor      cells 0..7, left/right, reward 1 on entering cell 7 (terminal), time limit 7:
                Q*(s, right) = gamma^(6 - s); only "right" everywhere reaches cell 7 from cell 0
  time limit    s0 or s1 at random; s0 -> s1 (reward 0) is cut by a time limit of one step;
                s1 -> end (reward 1). Bootstrapping from `final_obs` gives Q*(s0) = gamma;
                treating the cut as terminal gives 0, bootstrapping from the reset obs gives
                gamma (Q(s0) + Q(s1)) / 2, i.e. gamma / (2 - gamma) = 1/3 for gamma = 0.5.

Then the transforms, on the corridor run: the same seed gives bitwise identical params, different
seeds differ, and `vmap(train)` over two keys matches two single runs (bitwise, as it happens).
Every run is compiled once per module and shared through module-scoped fixtures; runs are a few
thousand env steps with one hidden layer of 16 units. A probe's tables are arguments of the
compiled program, not constants in it, and each run embeds its probe in the shape of its config's
runs (`embed`: extra observation features 0, extra actions copies of the probe's own, extra states
never reached), so that a config's probes train as one vmapped run: the four small probes in
plain DQN's, the corridor and time-limit probes in each DQN family member's. Those runs are one
compiled program (`probe_runs`); the two-bucket corridor run, which the transforms run again, is
its own.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs_mjx.core import AutoReset, Discrete, EnvSpec, State, pytree_dataclass, static_field
from jaxrl_robots import config
from jaxrl_robots.agents import make_agent
from jaxrl_robots.loop import make_train

# Agreement asked of learnt Q-values with the closed-form ones. Seeds 0-2 all land within 0.005;
# 0.05 still tells gamma = 0.5 from the 1/3 of a wrong bootstrap (see the time-limit probe).
Q_ATOL = 0.05


# ---- probe envs ----------------------------------------------------------------------------


@pytree_dataclass
class ProbeInfo:
    steps: jax.Array  # () int32, steps taken in this episode


@pytree_dataclass
class TabularProbe:
    """A finite MDP given by tables, with the protocol of `envs_mjx.core`; a pytree whose leaves
    are the tables, so that a program taking it as an argument serves every probe of its shapes.

    Observation, (obs_dim,) float32: row `s` of `obs_table` for state s.
    Action: () int32 in [0, A). Reward: `reward[s, a]`; the episode terminates where
    `terminal[s, a]` and is truncated after `time_limit` steps otherwise. A reset draws state s
    with probability `start[s]`. `metrics["success"]` is 1 on a step with reward >= 1. `physics`
    is the state index, () int32.
    """

    obs_table: np.ndarray  # (S, obs_dim) float32: the observation of each state
    next_state: np.ndarray  # (S, A) int32: the state an action leads to
    reward: np.ndarray  # (S, A) float32: the reward of taking an action in a state
    terminal: np.ndarray  # (S, A) bool: the action ends the episode (no bootstrap)
    start: np.ndarray  # (S,) float32: the probability of starting in each state
    time_limit: np.ndarray  # () int32: steps after which an episode is truncated
    max_steps: int = static_field()  # the spec's bound on an episode's steps, >= time_limit

    @property
    def spec(self) -> EnvSpec:
        return EnvSpec(obs_shape=(self.obs_table.shape[1],), action=Discrete(self.next_state.shape[1]),
                       max_steps=self.max_steps)

    def _obs(self, s: jax.Array) -> jax.Array:
        return jnp.asarray(self.obs_table, jnp.float32)[s]

    def reset(self, key: jax.Array) -> State:
        key_start, key_env = jax.random.split(key)
        start = jax.random.categorical(key_start, jnp.log(jnp.asarray(self.start, jnp.float32))).astype(jnp.int32)
        obs = self._obs(start)
        return State(
            obs=obs,
            reward=jnp.zeros((), jnp.float32),
            terminated=jnp.zeros((), bool),
            truncated=jnp.zeros((), bool),
            final_obs=obs,
            physics=start,
            info=ProbeInfo(steps=jnp.zeros((), jnp.int32)),
            metrics={"success": jnp.zeros((), jnp.float32)},
            key=key_env,
        )

    def step(self, state: State, action: jax.Array) -> State:
        s = state.physics
        s_next = jnp.asarray(self.next_state, jnp.int32)[s, action]
        reward = jnp.asarray(self.reward, jnp.float32)[s, action]
        terminated = jnp.asarray(self.terminal, bool)[s, action]
        steps = state.info.steps + 1
        obs = self._obs(s_next)
        return State(
            obs=obs,
            reward=reward,
            terminated=terminated,
            truncated=(steps >= self.time_limit) & ~terminated,
            final_obs=obs,
            physics=s_next,
            info=ProbeInfo(steps=steps),
            metrics={"success": (reward >= 1.0).astype(jnp.float32)},
            key=state.key,
        )


def tabular_probe(obs_table, next_state, reward, terminal, start_states, time_limit) -> TabularProbe:
    """A `TabularProbe` from nested tuples; a reset draws one of `start_states` uniformly."""
    num_states = len(obs_table)
    start = np.bincount(np.asarray(start_states), minlength=num_states) / len(start_states)
    return TabularProbe(obs_table=np.asarray(obs_table, np.float32), next_state=np.asarray(next_state, np.int32),
                        reward=np.asarray(reward, np.float32), terminal=np.asarray(terminal, bool),
                        start=start.astype(np.float32), time_limit=np.asarray(time_limit, np.int32),
                        max_steps=time_limit)


def embed(probe: TabularProbe, num_states: int, num_actions: int, obs_dim: int, max_steps: int) -> TabularProbe:
    """`probe` in a larger shape, the same MDP: extra observation features are 0, action a is the
    probe's action a mod A (the same next state, reward and end), and the extra states, never
    started in nor led to, end the episode at once (observation 0, reward 0)."""
    states, actions = probe.reward.shape
    extra = np.arange(states, num_states)
    copies = np.arange(num_actions) % actions

    def grow(table, filler):  # (S, A) -> (num_states, num_actions), of table's dtype
        rows = np.broadcast_to(filler, (len(extra), num_actions))
        return np.concatenate([table[:, copies], rows]).astype(table.dtype)

    obs_table = np.zeros((num_states, obs_dim), np.float32)
    obs_table[:states, : probe.obs_table.shape[1]] = probe.obs_table
    return TabularProbe(obs_table=obs_table, next_state=grow(probe.next_state, extra[:, None]),
                        reward=grow(probe.reward, np.float32(0.0)), terminal=grow(probe.terminal, True),
                        start=np.concatenate([probe.start, np.zeros(len(extra), np.float32)]),
                        time_limit=probe.time_limit, max_steps=max_steps)


ONE_STEP = tabular_probe(
    obs_table=((1.0,),), next_state=((0, 0),), reward=((1.0, 1.0),), terminal=((True, True),),
    start_states=(0,), time_limit=1,
)
OBS_REWARD = tabular_probe(
    obs_table=((1.0,), (-1.0,)), next_state=((0,), (1,)), reward=((1.0,), (-1.0,)), terminal=((True,), (True,)),
    start_states=(0, 1), time_limit=1,
)
TWO_STEP = tabular_probe(
    obs_table=((1.0, 0.0), (0.0, 1.0)), next_state=((1,), (1,)), reward=((0.0,), (1.0,)),
    terminal=((False,), (True,)), start_states=(0,), time_limit=2,
)
# The two-step probe's tables, started in either state, cut after one step.
TIME_LIMIT = tabular_probe(
    obs_table=((1.0, 0.0), (0.0, 1.0)), next_state=((1,), (1,)), reward=((0.0,), (1.0,)),
    terminal=((False,), (True,)), start_states=(0, 1), time_limit=1,
)

CORRIDOR_LENGTH = 8  # cells 0 .. 7; entering cell 7 ends the episode with reward 1
CORRIDOR = tabular_probe(
    obs_table=tuple(tuple(float(i == j) for j in range(CORRIDOR_LENGTH)) for i in range(CORRIDOR_LENGTH)),
    next_state=tuple((max(s - 1, 0), min(s + 1, CORRIDOR_LENGTH - 1)) for s in range(CORRIDOR_LENGTH)),
    reward=tuple((0.0, float(s + 1 == CORRIDOR_LENGTH - 1)) for s in range(CORRIDOR_LENGTH)),
    terminal=tuple((False, s + 1 >= CORRIDOR_LENGTH - 1) for s in range(CORRIDOR_LENGTH)),
    # Starts spread over the corridor, so that random exploration finds the goal; from cell 0 the
    # time limit leaves no step to spare.
    start_states=tuple(range(CORRIDOR_LENGTH - 1)),
    time_limit=CORRIDOR_LENGTH - 1,
)
LEFT, RIGHT = 0, 1


# ---- runs ----------------------------------------------------------------------------------

PROBE_OVERRIDES = (
    "agent.hidden=[16]",
    "agent.lr=0.005",
    "agent.target_update=soft",
    "agent.tau=0.05",
    "replay.kind=uniform",
    "replay.capacity=4096",
    "replay.batch_size=64",
    "explore.eps_start=1.0",
    "explore.eps_end=0.2",
    "explore.eps_decay_steps=2048",
    "train.num_envs=8",
    "train.total_env_steps=4096",
    "train.chunk_env_steps=1024",
    "train.learning_starts=256",
    # One episode per env: the greedy check's program computes no restarts.
    "train.eval_envs=8",
    "train.eval_episodes=1",
)

# The shapes runs embed their probes in (`embed`): states, actions, observation features, max steps.
SMALL_SHAPE = (2, 2, 2, 2)  # the one-step, obs-reward, two-step and time-limit probes
CORRIDOR_SHAPE = (CORRIDOR_LENGTH, 2, CORRIDOR_LENGTH, CORRIDOR_LENGTH - 1)  # the corridor's own


def _train(env: TabularProbe, key: jax.Array, hparams, cfg: config.Config):
    """A whole run on `env` as one program (final TrainState, per-chunk metrics); `env`'s tables
    are arguments of it."""
    agent, _ = make_agent(cfg, env.spec)
    return make_train(env, agent, cfg).train(key, hparams)


# One program per config and env shapes: the corridor run's, which the transforms run again.
train_program = jax.jit(_train, static_argnames="cfg")
# Q-values of params at obs, one program per (equal) agent and shapes.
q_values = jax.jit(lambda agent, params, obs: agent.q_values(params, obs), static_argnums=0)


@dataclasses.dataclass(frozen=True)
class Run:
    """A finished training run and what it was built from."""

    env: TabularProbe  # the probe as embedded
    cfg: config.Config
    agent: object
    hparams: object
    state: object  # final TrainState
    metrics: dict  # per-chunk metrics, leaves (num_chunks,)

    def train(self, key: jax.Array) -> tuple:
        """The run's program again at `key`: (final TrainState, metrics)."""
        return train_program(self.env, key, self.hparams, cfg=self.cfg)

    def q(self, obs) -> np.ndarray:
        """Q-values of the final online params: obs (B, probe obs_dim) -> (B, A), A the embedded
        actions (copies of the probe's own included); the embedding's extra features are 0."""
        obs = np.asarray(obs, np.float32)
        obs = np.pad(obs, ((0, 0), (0, self.env.obs_table.shape[1] - obs.shape[1])))
        return np.asarray(q_values(self.agent, self.state.agent.params, jnp.asarray(obs)))

    def final(self, name: str) -> float:
        return float(self.metrics[name][-1])


def train_probe(probe: TabularProbe, shape: tuple, *overrides: str, gamma: float | None = None) -> Run:
    """`probe` embedded in `shape` and trained with `overrides`, as `train_program`. `gamma`, a
    traced hyper-parameter (one a sweep varies in one program), goes into the hparams only."""
    env = embed(probe, *shape)
    cfg = config.load(None, [*PROBE_OVERRIDES, *overrides])
    agent, hparams = make_agent(cfg, env.spec)
    if gamma is not None:
        hparams = hparams.replace(gamma=jnp.asarray(gamma, jnp.float32))
    state, metrics = train_program(env, jax.random.key(cfg.train.seed), hparams, cfg=cfg)
    return Run(env=env, cfg=cfg, agent=agent, hparams=hparams, state=state, metrics=metrics)


TWO_STEP_GAMMA = 0.5
CORRIDOR_GAMMA = 0.9
# The corridor's runs: twice the probes' env steps, two updates per iteration.
CORRIDOR_RUN = ("train.total_env_steps=8192", "train.chunk_env_steps=2048", "train.updates_per_train=2")

# The rest of the DQN family (tests below). The C51 support [-1, 2] holds every return of these probes.
C51 = ("dqn.distributional=true", "agent.num_atoms=31", "agent.v_min=-1.0", "agent.v_max=2.0")
PER = ("replay.kind=prioritized", "replay.alpha=0.6", "replay.beta_start=0.4")
FAMILY = {
    "c51": C51,
    "per": PER,
    "double_per_nstep3_c51": (*C51, *PER, "dqn.double=true", "replay.n_step=3"),
    "dueling": ("dqn.dueling=true",),
}

# The runs of `probe_runs`, by config: (shape, overrides, {probe name: (probe, gamma or None)}).
SMALL_PROBES = {"one_step": (ONE_STEP, None), "obs_reward": (OBS_REWARD, None),
                "two_step": (TWO_STEP, TWO_STEP_GAMMA), "time_limit": (TIME_LIMIT, TWO_STEP_GAMMA)}
FAMILY_PROBES = {"corridor": (CORRIDOR, CORRIDOR_GAMMA), "time_limit": (TIME_LIMIT, TWO_STEP_GAMMA)}
PROBE_RUNS = {"dqn": (SMALL_SHAPE, (), SMALL_PROBES),
              **{member: (CORRIDOR_SHAPE, (*overrides, *CORRIDOR_RUN), FAMILY_PROBES)
                 for member, overrides in FAMILY.items()}}


def _stack(trees: list):
    return jax.tree.map(lambda *leaves: np.stack(leaves), *trees)


@pytest.fixture(scope="module")
def probe_runs() -> dict[str, dict[str, Run]]:
    """config name: {probe name: Run} for every run of `PROBE_RUNS`, all of them one compiled
    program: the probes of a config vmapped (a batch of embedded probes and of hparams, key 0 for
    each), so that XLA compiles each config's run once and what the configs share once."""
    setups = {}
    for name, (shape, overrides, probes) in PROBE_RUNS.items():
        cfg = config.load(None, [*PROBE_OVERRIDES, *overrides])
        envs = [embed(probe, *shape) for probe, _ in probes.values()]
        agent, hparams = make_agent(cfg, envs[0].spec)
        # gamma is traced (a sweep varies it in one program): set in the hparams only.
        hps = [hparams if gamma is None else hparams.replace(gamma=jnp.asarray(gamma, jnp.float32))
               for _, gamma in probes.values()]
        setups[name] = (cfg, agent, envs, hps)

    def train_all(envs: dict, hparams: dict) -> dict:
        return {name: jax.vmap(functools.partial(_train, cfg=cfg), in_axes=(0, None, 0))(
                    envs[name], jax.random.key(cfg.train.seed), hparams[name])
                for name, (cfg, *_) in setups.items()}

    trained = jax.jit(train_all)({name: _stack(envs) for name, (_, _, envs, _) in setups.items()},
                                 {name: _stack(hps) for name, (*_, hps) in setups.items()})
    runs = {}
    for name, (cfg, agent, envs, hps) in setups.items():
        state, metrics = trained[name]
        runs[name] = {probe: Run(env=env, cfg=cfg, agent=agent, hparams=hp,
                                 state=jax.tree.map(lambda x, i=i: x[i], state),
                                 metrics=jax.tree.map(lambda x, i=i: x[i], metrics))
                      for i, (probe, env, hp) in enumerate(zip(PROBE_RUNS[name][2], envs, hps, strict=True))}
    return runs


@pytest.fixture(scope="module")
def one_step_run(probe_runs) -> Run:
    return probe_runs["dqn"]["one_step"]


@pytest.fixture(scope="module")
def obs_reward_run(probe_runs) -> Run:
    return probe_runs["dqn"]["obs_reward"]


@pytest.fixture(scope="module")
def two_step_run(probe_runs) -> Run:
    return probe_runs["dqn"]["two_step"]


@pytest.fixture(scope="module")
def time_limit_run(probe_runs) -> Run:
    return probe_runs["dqn"]["time_limit"]


@pytest.fixture(scope="module")
def corridor_run() -> Run:
    """Its own program, which the transforms below run again."""
    # The paper's two-bucket replay: transitions into the goal go to the win bucket.
    return train_probe(CORRIDOR, CORRIDOR_SHAPE, "replay.kind=two_bucket", "replay.win_capacity=512", *CORRIDOR_RUN,
                       gamma=CORRIDOR_GAMMA)


# ---- probes --------------------------------------------------------------------------------


def test_one_step_reward_one_gives_q_one_for_every_action(one_step_run):
    q = one_step_run.q(ONE_STEP.obs_table)
    np.testing.assert_allclose(q, np.ones((1, 2)), atol=Q_ATOL)


def test_q_follows_the_observation_when_reward_equals_it(obs_reward_run):
    q = obs_reward_run.q(OBS_REWARD.obs_table)  # every action of the embedding: copies of the one
    np.testing.assert_allclose(q, np.broadcast_to([[1.0], [-1.0]], q.shape), atol=Q_ATOL)


def test_two_steps_discount_the_delayed_reward_once(two_step_run):
    q = two_step_run.q(TWO_STEP.obs_table)
    np.testing.assert_allclose(q, np.broadcast_to([[TWO_STEP_GAMMA], [1.0]], q.shape), atol=Q_ATOL)


def test_corridor_greedy_policy_reaches_the_goal(corridor_run):
    assert corridor_run.final("eval_success_rate") == 1.0
    q = corridor_run.q(CORRIDOR.obs_table[: CORRIDOR_LENGTH - 1])
    np.testing.assert_array_equal(np.argmax(q, axis=1), [RIGHT] * (CORRIDOR_LENGTH - 1))


def test_corridor_q_values_are_ordered_and_near_closed_form(corridor_run):
    q = corridor_run.q(CORRIDOR.obs_table[: CORRIDOR_LENGTH - 1])
    right = q[:, RIGHT]
    assert np.all(np.diff(right) > 0), right  # closer to the goal is worth more
    assert np.all(q[:, RIGHT] > q[:, LEFT]), q
    cells = np.arange(CORRIDOR_LENGTH - 1)
    # Right from s: the goal is 6 - s steps on. Left from s > 0: to s - 1, then right from there,
    # gamma^(1 + 7 - s); left from 0 stays at 0: gamma^(1 + 6).
    expected_right = CORRIDOR_GAMMA ** (CORRIDOR_LENGTH - 2 - cells)
    expected_left = CORRIDOR_GAMMA ** (1 + CORRIDOR_LENGTH - 2 - np.maximum(cells - 1, 0))
    np.testing.assert_allclose(right, expected_right, atol=Q_ATOL)
    np.testing.assert_allclose(q[:, LEFT], expected_left, atol=Q_ATOL)


def test_time_limit_bootstraps_from_final_obs(time_limit_run):
    q = time_limit_run.q(TIME_LIMIT.obs_table)
    # gamma = 0.5 against 0 (cut treated as terminal) and 1/3 (bootstrap from the reset obs).
    np.testing.assert_allclose(q, np.broadcast_to([[TWO_STEP_GAMMA], [1.0]], q.shape), atol=Q_ATOL)


def test_time_limit_transition_keeps_final_obs_and_discount_one():
    """One iteration on the time-limit probe from s0: obs_t is s1 though every env was reset."""
    cfg = config.load(None, PROBE_OVERRIDES)
    agent, hparams = make_agent(cfg, TIME_LIMIT.spec)
    trainer = make_train(TIME_LIMIT, agent, cfg)

    @jax.jit
    def first_transition(key):
        key_init, key_env = jax.random.split(key)
        state = trainer.init(key_init, hparams)
        env = AutoReset(TIME_LIMIT)
        s0 = jax.vmap(env.reset)(jax.random.split(key_env, cfg.train.num_envs))
        s0 = dataclasses.replace(s0, obs=jnp.broadcast_to(jnp.asarray([1.0, 0.0]), s0.obs.shape),
                                 physics=jnp.zeros_like(s0.physics))
        state = dataclasses.replace(state, env_state=s0)
        return trainer.act_and_step(state, hparams)

    state, batch, done = first_transition(jax.random.key(3))
    n = cfg.train.num_envs
    np.testing.assert_array_equal(np.asarray(batch.obs_tm1), np.tile([1.0, 0.0], (n, 1)))
    np.testing.assert_array_equal(np.asarray(batch.obs_t), np.tile([0.0, 1.0], (n, 1)))
    np.testing.assert_array_equal(np.asarray(batch.discount_t), np.ones(n))
    np.testing.assert_array_equal(np.asarray(batch.reward_t), np.zeros(n))
    assert np.all(np.asarray(state.env_state.truncated)) and np.all(np.asarray(done))
    assert np.all(np.asarray(state.env_state.info.steps) == 0)  # every env was reset


# ---- transforms ----------------------------------------------------------------------------
# On the corridor run: two actions and random starts, so exploration draws change the data, and
# two-bucket replay, whose sizes differ between seeds (the update's lax.cond becomes a select
# under vmap).


def _leaves(run_state) -> list[np.ndarray]:
    return [np.asarray(x) for x in jax.tree.leaves(run_state.agent.params)]


def test_same_seed_gives_bitwise_identical_params(corridor_run):
    state, _ = corridor_run.train(jax.random.key(0))
    for a, b in zip(_leaves(state), _leaves(corridor_run.state), strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.fixture(scope="module")
def corridor_seed_1(corridor_run) -> tuple:
    """The corridor run's program at key 1: (final state, metrics). Shared by the seed and vmap
    tests, which both compare against it."""
    return corridor_run.train(jax.random.key(1))


def test_different_seeds_give_different_params(corridor_run, corridor_seed_1):
    state, _ = corridor_seed_1
    assert any(not np.array_equal(a, b) for a, b in zip(_leaves(state), _leaves(corridor_run.state), strict=True))


def test_vmap_train_over_two_keys_matches_two_single_runs(corridor_run, corridor_seed_1):
    """The single runs are the corridor fixture's own (key 0, the seed the run was trained with:
    the same-seed test shows a rerun is bitwise the same) and key 1's."""
    keys = jnp.stack([jax.random.key(0), jax.random.key(1)])
    train = jax.jit(jax.vmap(functools.partial(_train, cfg=corridor_run.cfg), in_axes=(None, 0, None)))
    batched, batched_metrics = train(corridor_run.env, keys, corridor_run.hparams)
    singles = [(corridor_run.state, corridor_run.metrics), corridor_seed_1]
    for i, (single, single_metrics) in enumerate(singles):
        for a, b in zip(jax.tree.leaves(batched.agent.params), _leaves(single), strict=True):
            np.testing.assert_allclose(np.asarray(a)[i], b, atol=1e-5, rtol=1e-5)
        for name in ("episodes", "eval_mean_return", "env_steps"):
            np.testing.assert_allclose(np.asarray(batched_metrics[name])[i], np.asarray(single_metrics[name]),
                                       atol=1e-5)


# ---- the rest of the DQN family on the same probes -------------------------------------------
# C51, prioritised replay and the dueling network (`FAMILY`) must learn the same closed-form
# values; with n-step returns the learner's fixed point is lower (below).


def n_step_fixed_point(probe: TabularProbe, gamma: float, n: int, eps: float, sweeps: int = 200) -> np.ndarray:
    """Q (S, A) that Q-learning on uncorrected n-step returns settles at on `probe` when its replay
    holds eps-greedy behaviour: Q(s, a) = E[r_0 + gamma r_1 + ... + gamma^n max_b Q(s_n, b)], the
    actions after the first drawn eps-greedily from Q itself, the sum stopped at a terminal step.
    n = 1 gives Q*. Time limits are left out (they only shorten some windows, toward Q*)."""
    next_state, reward = np.asarray(probe.next_state), np.asarray(probe.reward)
    live = ~np.asarray(probe.terminal)
    num_states, num_actions = reward.shape
    q = np.zeros((num_states, num_actions))
    for _ in range(sweeps):
        behaviour = np.full((num_states, num_actions), eps / num_actions)
        behaviour[np.arange(num_states), q.argmax(1)] += 1.0 - eps
        value = q.max(1)  # after the last of the n steps: the max bootstrap
        for _ in range(n):
            window = reward + gamma * live * value[next_state]  # (S, A): one more step in front
            value = (behaviour * window).sum(1)  # the step before is drawn from the behaviour
        q = window
    return q


def test_n_step_fixed_point_is_the_closed_form_at_one_step_and_lower_at_three():
    cells = np.arange(CORRIDOR_LENGTH - 1)
    one = n_step_fixed_point(CORRIDOR, CORRIDOR_GAMMA, 1, 0.2)[:CORRIDOR_LENGTH - 1]
    np.testing.assert_allclose(one[:, RIGHT], CORRIDOR_GAMMA ** (CORRIDOR_LENGTH - 2 - cells), atol=1e-12)
    q3 = n_step_fixed_point(CORRIDOR, CORRIDOR_GAMMA, 3, 0.2)
    three = q3[:CORRIDOR_LENGTH - 1, RIGHT]
    # By hand, right from cell 5 (reward 0, to cell 6), then from 6: right (behaviour 0.9) the goal,
    # gamma; left (0.1) back to 5, then right (0.9) to 6 and gamma^3 max Q(6) = gamma^3, or left
    # (0.1) to 4 and gamma^3 max Q(4).
    right, left, g3 = 1.0 - 0.2 / 2, 0.2 / 2, CORRIDOR_GAMMA**3
    assert three[5] == pytest.approx(right * CORRIDOR_GAMMA + left * (right * g3 + left * g3 * q3[4].max()))
    assert three[6] == pytest.approx(1.0) and np.all(three[:6] < one[:6, RIGHT] - 0.01)


@pytest.fixture(scope="module", params=list(FAMILY), ids=list(FAMILY))
def family_corridor_run(request, probe_runs) -> Run:
    return probe_runs[request.param]["corridor"]


def test_family_corridor_greedy_reaches_goal_with_closed_form_q(family_corridor_run):
    run = family_corridor_run
    assert run.final("eval_success_rate") == 1.0
    q = run.q(CORRIDOR.obs_table[: CORRIDOR_LENGTH - 1])
    cells = np.arange(CORRIDOR_LENGTH - 1)
    cfg = run.cfg
    if cfg.replay.n_step == 1:
        np.testing.assert_allclose(q[:, RIGHT], CORRIDOR_GAMMA ** (CORRIDOR_LENGTH - 2 - cells), atol=Q_ATOL)
    else:
        # The replay's last 4 096 transitions all come from epsilon = eps_end. Measured, seeds 0-5:
        # 0.016-0.058 below Q* at cells 0-5, within 0.013 of this fixed point
        # (0.019-0.047 below Q*), so Q* within 0.05 passed or failed with the seed. 0.03 here, which
        # Q* itself would miss at 5 of the 7 cells.
        expected = n_step_fixed_point(CORRIDOR, CORRIDOR_GAMMA, cfg.replay.n_step, cfg.explore.eps_end)
        np.testing.assert_allclose(q[:, RIGHT], expected[: CORRIDOR_LENGTH - 1, RIGHT], atol=0.03)


@pytest.mark.parametrize("variant", ["c51", "per"])
def test_family_time_limit_bootstraps_from_final_obs(variant, probe_runs):
    """The time-limit probe embedded in the corridor's shape and trained as the member's corridor
    run is."""
    q = probe_runs[variant]["time_limit"].q(TIME_LIMIT.obs_table)
    np.testing.assert_allclose(q, np.broadcast_to([[TWO_STEP_GAMMA], [1.0]], q.shape), atol=Q_ATOL)
