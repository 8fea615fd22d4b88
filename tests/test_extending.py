"""docs/extending.md's worked examples, run: the toy env (tests/toy_env.py) registered, stepped
against a hand-worked sequence, and learned by Double DQN through `run.train` and the command
line; and every code excerpt the guide shows found, line for line, in the file and definition it
names, so the guide fails here when the code it describes moves."""

from __future__ import annotations

import ast
import dataclasses
import json
import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from toy_env import PointInfo, PointLine, PointLineConfig

import envs_mjx
from envs_mjx.core import AutoReset, Discrete, EnvSpec
from jaxrl_robots import config, run, sweep
from jaxrl_robots.agents import hparams
from jaxrl_robots.agents.dqn import make_dqn
from jaxrl_robots.config import ConfigError

import helpers

ROOT = Path(__file__).resolve().parents[1]
GUIDE = ROOT / "docs" / "extending.md"
TOY_TOML = ROOT / "tests" / "toy_env.toml"

# <!-- excerpt: PATH --> or <!-- excerpt: PATH DOTTED.NAME --> right above a fenced code block.
EXCERPT = re.compile(r"<!-- excerpt: (\S+)(?: (\S+))? -->\n```\w*\n(.*?)```", re.S)
EXCERPTS = EXCERPT.findall(GUIDE.read_text(encoding="utf-8"))


@pytest.fixture(scope="module")
def point_line():
    """PointLine registered as "point_line" for this module's tests and unregistered after: a
    registration that outlived them would show other modules an env outside the package's table."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(envs_mjx, "_REGISTERED", dict(envs_mjx._REGISTERED))
        envs_mjx.register("point_line", PointLine, PointLineConfig)
        yield "point_line"


# ---- the registry ----------------------------------------------------------------------------


def test_register_makes_the_env_by_name_with_its_settings(point_line):
    assert point_line in envs_mjx.names()
    env = envs_mjx.make(point_line, cells=5, max_steps=4)
    assert isinstance(env, PointLine) and env.config == PointLineConfig(cells=5, max_steps=4)
    assert env.spec.obs_shape == (2,) and env.spec.action.n == 3 and env.spec.max_steps == 4


def test_a_registered_env_is_checked_as_the_built_in_ones(point_line):
    with pytest.raises(ValueError, match=r"^env\.params\.cells = 1: must be >= 2$"):
        envs_mjx.make(point_line, cells=1)
    with pytest.raises(envs_mjx.UnknownEnvError, match=r"^env\.params\.cells = 2\.5: must be an integer$"):
        envs_mjx.make(point_line, cells=2.5)
    with pytest.raises(envs_mjx.UnknownEnvError, match=r"^env\.params\.width: unknown setting of 'point_line'"):
        envs_mjx.make(point_line, width=3)


@pytest.mark.parametrize("name", ["point_line", "cartpole", "brax:ant"])
def test_register_refuses_a_taken_name_in_one_line(point_line, name):
    with pytest.raises(ValueError, match=rf"^env '{name}': the name is taken \(.*\); pick another$"):
        envs_mjx.register(name, PointLine, PointLineConfig)


def test_register_refuses_a_config_that_is_not_a_dataclass(point_line):
    with pytest.raises(ValueError, match=r"config_cls must be a dataclass"):
        envs_mjx.register("point_line_2", PointLine, dict)
    assert "point_line_2" not in envs_mjx.names()


# ---- the toy env's dynamics, against hand-worked steps -----------------------------------------


def _roll(env: PointLine, state, actions):
    """The states after each of `actions`, stepped one at a time (the reference: a plain loop)."""
    step = jax.jit(env.step)
    out = []
    for action in actions:
        state = step(state, jnp.int32(action))
        out.append(state)
    return out


def test_point_line_walks_to_the_goal_as_worked_by_hand():
    # 8 cells, from cell 2 to goal cell 5: right, stay, left, right, right, right visits
    # 3, 3, 2, 3, 4, 5; only the last step reaches the goal: reward 1 and terminated there.
    env = PointLine(PointLineConfig(cells=8, max_steps=10))
    states = _roll(env, env.reset_to(jnp.int32(2), jnp.int32(5), jax.random.key(0)), [2, 1, 0, 2, 2, 2])
    np.testing.assert_array_equal([int(s.physics) for s in states], [3, 3, 2, 3, 4, 5])
    np.testing.assert_allclose([s.obs for s in states], [[p / 7, 5 / 7] for p in (3, 3, 2, 3, 4, 5)], rtol=1e-6)
    np.testing.assert_array_equal([float(s.reward) for s in states], [0, 0, 0, 0, 0, 1])
    np.testing.assert_array_equal([bool(s.terminated) for s in states], [False] * 5 + [True])
    np.testing.assert_array_equal([float(s.metrics["success"]) for s in states], [0, 0, 0, 0, 0, 1])
    assert not any(bool(s.truncated) for s in states)
    assert [int(s.info.steps) for s in states] == [1, 2, 3, 4, 5, 6]


def test_point_line_holds_at_the_ends_and_truncates_at_the_time_limit():
    # From cell 0 toward goal 3 with max_steps 3: left, left, stay keep it at 0; step 3 truncates.
    env = PointLine(PointLineConfig(cells=4, max_steps=3))
    states = _roll(env, env.reset_to(jnp.int32(0), jnp.int32(3), jax.random.key(0)), [0, 0, 1])
    assert [int(s.physics) for s in states] == [0, 0, 0]
    assert [bool(s.truncated) for s in states] == [False, False, True]
    assert not any(bool(s.terminated) for s in states)
    states = _roll(env, env.reset_to(jnp.int32(3), jnp.int32(0), jax.random.key(0)), [2])
    assert int(states[0].physics) == 3


def test_point_line_resets_with_the_goal_on_another_cell():
    env = PointLine(PointLineConfig(cells=5))
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(1), 1000))
    position, goal = np.asarray(states.physics), np.asarray(states.info.goal)
    assert np.all(position != goal)
    assert set(position) == set(goal) == set(range(5))
    np.testing.assert_allclose(states.obs, np.stack([position, goal], axis=1) / 4, rtol=1e-6)
    assert isinstance(states.info, PointInfo) and not np.any(states.terminated | states.truncated)


def test_autoreset_keeps_the_goal_observation_in_final_obs_and_counts_the_success():
    # From cell 1 to goal 2, one step right ends the episode; AutoReset starts the next one.
    env = AutoReset(PointLine(PointLineConfig(cells=8)))
    first = env.reset(jax.random.key(0))
    state = dataclasses.replace(first, obs=jnp.asarray([1 / 7, 2 / 7], jnp.float32), physics=jnp.int32(1),
                                info=PointInfo(goal=jnp.int32(2), steps=jnp.int32(0)))
    stepped = jax.jit(env.step)(state, jnp.int32(2))
    np.testing.assert_allclose(stepped.final_obs, [2 / 7, 2 / 7], rtol=1e-6)
    assert int(stepped.info.steps) == 0 and int(stepped.physics) != int(stepped.info.goal)
    assert float(stepped.metrics["done_success"]) == 1.0 and float(stepped.metrics["done_return"]) == 1.0


# ---- learning it ----------------------------------------------------------------------------


def random_success_rate(cells: int, max_steps: int) -> float:
    """The exact share of episodes that uniformly random actions end at the goal within `max_steps`,
    over the reset's equally likely (start, goal) pairs: a Markov chain on the cells, the goal absorbing."""
    reached = 0.0
    for goal in range(cells):
        mass = np.where(np.arange(cells) == goal, 0.0, 1.0 / (cells - 1))  # starts, the goal excluded
        for _ in range(max_steps):
            moved = np.zeros(cells)
            for shift in (-1, 0, 1):
                np.add.at(moved, np.clip(np.arange(cells) + shift, 0, cells - 1), mass / 3)
            reached += moved[goal] / cells
            mass = np.where(np.arange(cells) == goal, 0.0, moved)
    return reached


def test_double_dqn_learns_point_line_far_above_a_random_policy(point_line, jax_cache_dir, tmp_path):
    # Seed 0 through the Python API, seed 1 through the command line, as the guide shows both.
    cfg = config.load(TOY_TOML)
    assert random_success_rate(2, 1) == pytest.approx(1 / 3)  # by hand: one of three actions reaches it
    random_rate = random_success_rate(PointLineConfig().cells, cfg.env_params["max_steps"])
    assert random_rate < 0.5
    run.train(cfg, tmp_path / "seed0", progress=False)
    api = run.evaluate(tmp_path / "seed0")  # eval.episodes greedy episodes at a seed other than training's
    cli = helpers.call("train", str(TOY_TOML), "--out", str(tmp_path / "seed1"), "--set", "train.seed=1",
                       "--no-progress", "--eval")
    assert cli.rc == 0, cli.stderr
    for result in (api, json.loads(cli.stdout)["eval"]):
        assert result["episodes"] == 256
        assert result["success_rate"] >= 0.95, (result, random_rate)


# ---- the guide's excerpts -------------------------------------------------------------------


def _name_of(node: ast.AST) -> str | None:
    if isinstance(node, (ast.ClassDef, ast.FunctionDef)):
        return node.name
    if isinstance(node, ast.Assign) and isinstance(node.targets[0], ast.Name):
        return node.targets[0].id
    return None


def _definition(path: str, dotted: str) -> str:
    """The source text of the definition `dotted` (`Class.method`, a function, a module-level
    assignment) in the file `path` of the repository."""
    text = (ROOT / path).read_text(encoding="utf-8")
    body, node = ast.parse(text).body, None
    for part in dotted.split("."):
        node = next((n for n in body if _name_of(n) == part), None)
        assert node is not None, f"docs/extending.md shows {dotted} of {path}, which has no {part}"
        body = getattr(node, "body", [])
    return ast.get_source_segment(text, node)


@pytest.mark.parametrize("path, dotted, shown", EXCERPTS, ids=[f"{p}:{d}" if d else p for p, d, _ in EXCERPTS])
def test_the_guides_excerpt_is_in_the_code(path, dotted, shown):
    """A whole-file excerpt is the file; a definition's excerpt is its lines in order, `...` for
    lines left out, indentation aside."""
    if not dotted:
        assert shown == (ROOT / path).read_text(encoding="utf-8"), f"docs/extending.md's copy of {path} differs"
        return
    source = iter(line.strip() for line in _definition(path, dotted).splitlines())
    for line in (s.strip() for s in shown.splitlines()):
        if line and line != "...":
            assert any(line == s for s in source), f"{path} {dotted} has no line {line!r} (in the guide's order)"


def test_the_guide_shows_every_place_an_agent_option_touches():
    places = {(p, d) for p, d, _ in EXCERPTS}
    assert {("tests/toy_env.py", ""), ("tests/toy_env.toml", ""), ("jaxrl_robots/config.py", "DQNConfig"),
            ("jaxrl_robots/config.py", "AgentConfig"), ("jaxrl_robots/config.py", "_cross_field_checks"),
            ("jaxrl_robots/agents/dqn.py", "action_gap"), ("jaxrl_robots/agents/dqn.py", "DQN.scalar_errors")} <= places
    # An option is one field plus its logic: no copy into the agent, the hparams or the sweep.
    assert not {p for p, _ in places} & {"jaxrl_robots/agents/__init__.py", "jaxrl_robots/sweep.py"}
    assert ("jaxrl_robots/agents/dqn.py", "make_dqn") not in places


def test_the_guides_agent_option_reaches_the_agent_and_is_range_checked():
    field = {f.name: f for f in dataclasses.fields(config.DQNConfig)}["advantage_alpha"]
    assert field.type == "float" and field.default == 0.0 and not field.metadata["traced"]
    with pytest.raises(ConfigError, match=r"^dqn\.advantage_alpha = 1\.0: must be in \[0, 1\) \(0 = off\)$"):
        config.load(None, ["dqn.advantage_alpha=1.0"])
    with pytest.raises(ConfigError, match=r"^dqn\.advantage_alpha = 0\.5: must be 0 with dqn\.distributional"):
        config.load(None, ["dqn.advantage_alpha=0.5", "dqn.distributional=true"])
    spec = EnvSpec(obs_shape=(2,), action=Discrete(3), max_steps=10)
    assert make_dqn(config.load(None, ["dqn.advantage_alpha=0.5"]), spec).options.advantage_alpha == 0.5
    assert "dqn.advantage_alpha" not in config.traced_fields("dqn")  # static: a value per program
    assert "advantage_alpha" not in hparams(config.load(None, ["dqn.advantage_alpha=0.5"])).names


def test_the_guides_swept_option_reaches_the_hparams_and_the_sweep():
    assert config.traced_fields("dqn")["agent.gamma"] == "gamma"
    assert float(hparams(config.load(None, ["agent.gamma=0.5"])).gamma) == 0.5
    members = sweep.members(config.load(None), [0], {"agent.gamma": [0.9, 0.99]})
    assert [dict(m.values) for m in members] == [{"agent.gamma": 0.9}, {"agent.gamma": 0.99}]
