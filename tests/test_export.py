"""`jaxrl-robots export` and the numpy-only runtime against the JAX policy they came from.

The reference is always the agent itself, `agent.q_values(params, obs)` and `agent.greedy(state,
obs)` under `jax.jit`, on 10 000 observations spread as the env's own (Acrobot: unit-circle
coordinates and angular velocities up to its bounds). Each network variant (Q head or C51, with and
without layer norm; 6-512-256-3 as on the robot) is built, jitted and exported once per module.
Layer norm's scale and offset are drawn at random, not left at 1 and 0, so a runtime that skipped
them would fail. DDPG-family actors (plain, and branched with layer norm as in the spherical
paper) are checked the same way against `agent.greedy`, on a two-dimensional box whose second
dimension has a zero lower bound (the paper's fork and wheel torques).
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import re
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import jax
import numpy as np
import pytest

import envs_mjx
from envs_mjx.core import Box, EnvSpec
from jaxrl_robots import checkpoint, cli, config, export, nets, run
from jaxrl_robots.agents import make_agent
from jaxrl_robots.agents.ddpg import make_ddpg
from jaxrl_robots.policy_runtime import Policy, PolicyFileError

from helpers import assert_one_line_error, call

REPO = Path(__file__).resolve().parent.parent
RESULTS_DIR = REPO / "experiments" / "results" / "panda_ddqn_strict"
NUM_OBS = 10_000
Q_ATOL = 1e-5
# Acrobot observation spread: cos/sin of uniform angles have std 1/sqrt(2); the angular velocities
# are bounded by 4 pi and 9 pi rad/s, taken here as 3 standard deviations.
ACROBOT_OBS_STD = np.array([0.71, 0.71, 0.71, 0.71, 4 * np.pi / 3, 9 * np.pi / 3], np.float32)
C51_SUPPORT = {"num_atoms": 51, "v_min": -5.0, "v_max": 5.0}

# Per variant, the config sections' changes.
VARIANTS = {
    "q": {},
    "q_layer_norm": {"agent": {"layer_norm": True}},
    "c51": {"agent": C51_SUPPORT, "dqn": {"distributional": True}},
    "c51_layer_norm": {"agent": {**C51_SUPPORT, "layer_norm": True}, "dqn": {"distributional": True}},
    "dueling": {"dqn": {"dueling": True}},  # exported folded into a plain MLP (nets.fold_dueling)
}


ACTOR_VARIANTS = {
    "actor": {},
    "actor_branched_layer_norm": {"ddpg": {"actor_hidden": (64, 64, 64, 32), "actor_branch_layer": 3,
                                           "actor_layer_norm": True}},
}
ACTOR_SPEC = EnvSpec(obs_shape=(6,), action=Box(low=(-1.0, 0.0), high=(1.0, 2.0)), max_steps=10)
ACTION_ATOL = 1e-5


def randomise_layer_norm(params: nets.Params, key: jax.Array) -> nets.Params:
    """Params with every layer norm scale ~ 1 + 0.5 N(0, 1) and offset ~ 0.3 N(0, 1)."""
    out = []
    for i, layer in enumerate(params):
        if "scale" in layer:
            key_scale, key_offset = jax.random.split(jax.random.fold_in(key, i))
            layer = dict(layer, scale=1.0 + 0.5 * jax.random.normal(key_scale, layer["scale"].shape),
                         offset=0.3 * jax.random.normal(key_offset, layer["offset"].shape))
        out.append(layer)
    return out


def randomise_actor_layer_norm(actor: nets.Params, key: jax.Array) -> nets.Params:
    """`randomise_layer_norm` on a plain actor, or on the trunk and each head of a branched one."""
    if isinstance(actor, list):
        return randomise_layer_norm(actor, key)
    return {"trunk": randomise_layer_norm(actor["trunk"], key),
            "heads": tuple(randomise_layer_norm(head, jax.random.fold_in(key, 100 + j))
                           for j, head in enumerate(actor["heads"]))}


def assert_same_greedy_actions(actions: np.ndarray, q_jax: np.ndarray, greedy_jax: np.ndarray):
    """Identical actions, except where JAX's best two Q-values are within float32 noise of each other;
    there the runtime's pick must be within Q_ATOL of the best (and such ties must be rare)."""
    top2 = np.sort(q_jax, axis=-1)[:, -2:]
    tie = top2[:, 1] - top2[:, 0] < 2 * Q_ATOL
    assert tie.sum() <= 10, tie.sum()
    np.testing.assert_array_equal(actions[~tie], greedy_jax[~tie])
    picked = np.take_along_axis(q_jax, actions[:, None].astype(np.int64), axis=-1)[:, 0]
    assert np.all(top2[tie, 1] - picked[tie] <= Q_ATOL)


def q_and_greedy(agent, agent_state, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`agent.q_values(agent_state.params, obs)` and `agent.greedy(agent_state, obs)`, both jitted
    into one program (one compile per agent)."""
    both = jax.jit(lambda s, o: (agent.q_values(s.params, o), agent.greedy(s, o)))
    return tuple(np.asarray(x) for x in both(agent_state, obs))


@pytest.fixture(scope="module")
def observations() -> np.ndarray:
    return (np.random.default_rng(0).standard_normal((NUM_OBS, 6)) * ACROBOT_OBS_STD).astype(np.float32)


@pytest.fixture(scope="module", params=list(VARIANTS))
def exported(request, tmp_path_factory, observations) -> SimpleNamespace:
    """A random-initialised Acrobot DQN 6-512-256-3 of one variant, exported, loaded, and its JAX outputs."""
    changes = VARIANTS[request.param]
    cfg = config.replace(config.load(), env={"name": "acrobot"},
                         agent={"hidden": (512, 256), **changes.get("agent", {})}, dqn=changes.get("dqn", {}))
    env = envs_mjx.make(cfg.env.name)
    agent, _ = make_agent(cfg, env.spec)
    state = agent.init(jax.random.key(1))
    if isinstance(state.params, list):  # a dueling network (a dict of streams) has no layer norm here
        state = dataclasses.replace(state, params=randomise_layer_norm(state.params, jax.random.key(2)))
    path = tmp_path_factory.mktemp(request.param) / "policy.npz"
    meta = export.export_policy(path, cfg, env, agent, state.params)
    q_jax, greedy_jax = q_and_greedy(agent, state, observations)
    return SimpleNamespace(name=request.param, cfg=cfg, agent=agent, path=path, meta=meta, policy=Policy.load(path),
                           q_jax=q_jax, greedy_jax=greedy_jax)


@pytest.fixture(scope="module", params=list(ACTOR_VARIANTS))
def exported_actor(request, tmp_path_factory, observations) -> SimpleNamespace:
    """A random-initialised DDPG actor of one variant on ACTOR_SPEC, exported, loaded, and its JAX actions."""
    cfg = config.replace(config.load(), agent={"algo": "ddpg", "hidden": (64, 64)}, **ACTOR_VARIANTS[request.param])
    agent = make_ddpg(cfg, ACTOR_SPEC)
    state = agent.init(jax.random.key(1))
    state = dataclasses.replace(state, actor=randomise_actor_layer_norm(state.actor, jax.random.key(2)))
    path = tmp_path_factory.mktemp(request.param) / "policy.npz"
    meta = export.export_policy(path, cfg, None, agent, state.actor)
    return SimpleNamespace(name=request.param, cfg=cfg, agent=agent, path=path, meta=meta, policy=Policy.load(path),
                           greedy_jax=np.asarray(jax.jit(agent.greedy)(state, observations)))


@pytest.fixture(scope="module")
def cartpole_run(tmp_path_factory) -> SimpleNamespace:
    """A run directory as `run.train` leaves it (config.toml, policy.npz) for a CartPole DQN with layer norm."""
    cfg = config.replace(config.load(), env={"name": "cartpole"}, agent={"hidden": (32, 16), "layer_norm": True})
    run_dir = tmp_path_factory.mktemp("cartpole") / "run"
    run_dir.mkdir()
    (run_dir / run.CONFIG_FILE).write_text(run.dump_toml(cfg))
    trainer, _ = run.build(cfg)
    params = randomise_layer_norm(trainer.agent.init(jax.random.key(3)).params, jax.random.key(4))
    checkpoint.save(run_dir / run.POLICY_FILE, params, meta={"env": cfg.env.name, "algo": cfg.agent.algo})
    path = run_dir.parent / "exported.npz"
    export.export_run(run_dir, path)
    return SimpleNamespace(dir=run_dir, cfg=cfg, agent=trainer.agent, params=params, exported=path)


# ---- the runtime stands alone ----------------------------------------------------------------


def test_importing_the_runtime_does_not_import_jax():
    code = ("import jaxrl_robots.policy_runtime, sys; "
            "assert not any(m == 'jax' or m.startswith('jax.') for m in sys.modules), sorted(sys.modules)")
    result = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr


# ---- the runtime against the JAX policy --------------------------------------------------------


def test_batched_q_values_match_the_agent(exported, observations):
    q = exported.policy.q_values(observations)
    assert q.dtype == np.float32 and q.shape == (NUM_OBS, exported.agent.num_actions)
    np.testing.assert_allclose(q, exported.q_jax, rtol=0, atol=Q_ATOL)


def test_single_observation_q_values_match_the_agent(exported, observations):
    q = np.stack([exported.policy.q_values(obs) for obs in observations])
    assert q.dtype == np.float32
    np.testing.assert_allclose(q, exported.q_jax, rtol=0, atol=Q_ATOL)


def test_batched_actions_match_the_greedy_policy(exported, observations):
    actions = exported.policy.act(observations)
    assert actions.dtype == np.int32 and actions.shape == (NUM_OBS,)
    assert_same_greedy_actions(actions, exported.q_jax, exported.greedy_jax)


def test_single_observation_actions_match_the_greedy_policy(exported, observations):
    actions = [exported.policy.act(obs) for obs in observations]
    assert all(type(a) is int for a in actions)
    assert_same_greedy_actions(np.asarray(actions), exported.q_jax, exported.greedy_jax)


def test_single_calls_return_fresh_arrays_not_the_runtime_buffers(exported, observations):
    first = exported.policy.q_values(observations[0])
    exported.policy.q_values(observations[1])
    np.testing.assert_array_equal(first, exported.policy.q_values(observations[0]))


def test_observations_of_another_width_are_refused(exported):
    with pytest.raises(ValueError, match=r"takes \(6,\) or \(B, 6\)"):
        exported.policy.act(np.zeros(7, np.float32))
    with pytest.raises(ValueError, match="shape"):
        exported.policy.act(np.zeros((2, 3, 6), np.float32))


def test_actor_actions_match_the_jax_actor_batched_and_one_by_one(exported_actor, observations):
    batched = exported_actor.policy.act(observations)
    assert batched.dtype == np.float32 and batched.shape == (NUM_OBS, 2)
    np.testing.assert_allclose(batched, exported_actor.greedy_jax, rtol=0, atol=ACTION_ATOL)
    single = np.stack([exported_actor.policy.act(obs) for obs in observations[:2000]])
    assert single.dtype == np.float32
    np.testing.assert_allclose(single, exported_actor.greedy_jax[:2000], rtol=0, atol=ACTION_ATOL)
    assert np.all(batched[:, 1] >= 0) and np.all(batched[:, 1] <= 2) and np.all(np.abs(batched[:, 0]) <= 1)
    # Both dimensions vary, so neither branch (nor the trunk) is dead in this check.
    assert np.all(exported_actor.greedy_jax.std(0) > 0.01)


def test_actor_single_calls_return_fresh_arrays(exported_actor, observations):
    first = exported_actor.policy.act(observations[0])
    exported_actor.policy.act(observations[1])
    np.testing.assert_array_equal(first, exported_actor.policy.act(observations[0]))


def test_actor_file_holds_the_trunk_and_one_branch_per_action_dimension(exported_actor):
    meta = exported_actor.meta
    assert meta["action"] == {"type": "box", "low": [-1.0, 0.0], "high": [1.0, 2.0]}
    assert meta["network"]["head"] == {"type": "actor"}
    assert meta["check"]["num_obs"] == export.CHECK_NUM_OBS and meta["check"]["max_abs_action_error"] < ACTION_ATOL
    with np.load(exported_actor.path, allow_pickle=False) as data:
        arrays = {name: data[name] for name in data.files}
    assert json.loads(arrays["meta"].item()) == meta
    if exported_actor.name == "actor":
        assert (meta["network"]["sizes"], meta["network"]["branch_layer"]) == ([6, 64, 64, 2], 0)
        assert set(arrays) == {f"layer{i}/{p}" for i in range(3) for p in ("w", "b")} | {"meta"}
        return
    assert (meta["network"]["sizes"], meta["network"]["branch_layer"]) == ([6, 64, 64, 64, 32, 2], 3)
    assert meta["network"]["layer_norm"] is True
    trunk = {f"layer{i}/{p}" for i in range(3) for p in ("w", "b", "scale", "offset")}
    branches = {f"branch{j}/layer3/{p}" for j in range(2) for p in ("w", "b", "scale", "offset")}
    branches |= {f"branch{j}/layer4/{p}" for j in range(2) for p in ("w", "b")}
    assert set(arrays) == trunk | branches | {"meta"}
    assert arrays["branch1/layer3/w"].shape == (64, 32) and arrays["branch1/layer4/w"].shape == (32, 1)


def test_an_actor_has_no_q_values(exported_actor, observations):
    with pytest.raises(ValueError, match="no Q-values"):
        exported_actor.policy.q_values(observations[0])


# ---- the file --------------------------------------------------------------------------------


def test_file_holds_float32_weights_and_json_meta_without_pickle(exported):
    sizes = exported.meta["network"]["sizes"]
    assert sizes[:2] == [6, 512] and len(sizes) == 4
    with np.load(exported.path, allow_pickle=False) as data:
        arrays = {name: data[name] for name in data.files}
    names = {f"layer{i}/{p}" for i in range(3) for p in ("w", "b")}
    if exported.cfg.agent.layer_norm:
        names |= {f"layer{i}/{p}" for i in range(2) for p in ("scale", "offset")}
    if exported.meta["network"]["head"]["type"] == "c51":
        names.add("head/support")
    assert set(arrays) == names | {"meta"}
    assert all(arrays[n].dtype == np.float32 for n in names)
    assert [arrays[f"layer{i}/w"].shape for i in range(3)] == list(zip(sizes[:-1], sizes[1:], strict=True))
    assert json.loads(arrays["meta"].item()) == exported.meta


def test_meta_describes_env_actions_network_and_config(exported):
    meta, cfg = exported.meta, exported.cfg
    assert meta["format"] == "jaxrl-robots-policy-1"
    assert meta["framework"]["name"] == "jaxrl-robots"
    assert meta["framework"]["version"] == export.framework_version()
    assert meta["env"] == {"name": "acrobot", "params": {}, "obs_shape": [6], "obs_dtype": "float32",
                           "obs_names": None}  # Acrobot exposes no obs_names
    assert meta["action"] == {"type": "discrete", "num_actions": 3}
    network = meta["network"]
    assert network["layer_norm"] is cfg.agent.layer_norm
    assert (network["activation"], network["layer_norm_eps"]) == ("relu", nets.LAYER_NORM_EPS)
    assert meta["config"] == json.loads(json.dumps(config.to_dict(cfg)))
    assert meta["check"]["num_obs"] == export.CHECK_NUM_OBS and meta["check"]["max_abs_q_error"] < Q_ATOL


def test_meta_names_the_head(exported):
    network = exported.meta["network"]
    if exported.name.startswith("c51"):
        assert network["head"] == {"type": "c51", "num_atoms": 51, "v_min": -5.0, "v_max": 5.0}
        assert network["sizes"] == [6, 512, 256, 3 * 51]
        with np.load(exported.path, allow_pickle=False) as data:
            np.testing.assert_array_equal(data["head/support"], np.asarray(exported.agent.support))
    else:
        assert network["head"] == {"type": "q"}
        # dueling: the two 256-wide streams side by side as one hidden layer
        assert network["sizes"] == [6, 512, 512 if exported.name == "dueling" else 256, 3]


def test_obs_names_of_a_wrapped_env_are_recorded(cartpole_run):
    @dataclasses.dataclass(frozen=True)
    class Named:
        env: object
        obs_names: tuple = ("x_m", "velocity_m_s", "angle_rad", "angular_velocity_rad_s")

    wrapped = SimpleNamespace(env=Named(env=None))  # as AutoReset keeps the inner env
    meta = export.policy_meta(cartpole_run.cfg, wrapped, cartpole_run.agent)
    assert meta["env"]["obs_names"] == list(Named.obs_names)


# ---- what cannot be exported is refused --------------------------------------------------------


def test_an_agent_the_runtime_does_not_know_is_refused(cartpole_run, tmp_path):
    class PolicyGradient:
        pass

    with pytest.raises(export.ExportError, match="cannot export a PolicyGradient agent"):
        export.export_policy(tmp_path / "p.npz", cartpole_run.cfg, None, PolicyGradient(), [])
    assert not (tmp_path / "p.npz").exists()


def test_params_with_a_leaf_the_runtime_does_not_run_are_refused(cartpole_run, tmp_path):
    params = [dict(cartpole_run.params[0], noise_w=cartpole_run.params[0]["w"]), *cartpole_run.params[1:]]
    with pytest.raises(export.ExportError, match="layer 0.*noise_w"):
        export.export_policy(tmp_path / "p.npz", cartpole_run.cfg, None, cartpole_run.agent, params)


def test_a_network_the_runtime_does_not_reproduce_is_refused(cartpole_run, tmp_path):
    """A head added to the agent but not to the runtime (here a mean subtraction)."""
    agent_type = type(cartpole_run.agent)

    class Dueling(agent_type):
        def q_values(self, params, obs):
            q = super().q_values(params, obs)
            return q - q.mean(axis=-1, keepdims=True)

    agent = Dueling(**{f.name: getattr(cartpole_run.agent, f.name) for f in dataclasses.fields(agent_type)})
    with pytest.raises(export.ExportError, match="does not reproduce"):
        export.export_policy(tmp_path / "p.npz", cartpole_run.cfg, None, agent, cartpole_run.params)
    assert not (tmp_path / "p.npz").exists()


def test_a_dueling_network_with_layer_norm_is_refused(tmp_path):
    cfg = config.replace(config.load(), env={"name": "cartpole"}, agent={"layer_norm": True},
                         dqn={"dueling": True})
    agent, _ = make_agent(cfg, envs_mjx.make("cartpole").spec)
    params = agent.init(jax.random.key(0)).params
    with pytest.raises(export.ExportError, match="dueling network with layer norm"):
        export.export_policy(tmp_path / "p.npz", cfg, None, agent, params)
    assert not (tmp_path / "p.npz").exists()


# ---- files the runtime refuses --------------------------------------------------------------


def _arrays(path: Path) -> dict:
    with np.load(path, allow_pickle=False) as data:
        return {name: data[name] for name in data.files}


def _with_meta(arrays: dict, **changes) -> dict:
    meta = json.loads(arrays["meta"].item())
    for dotted, value in changes.items():
        *parents, leaf = dotted.split("__")
        node = meta
        for name in parents:
            node = node[name]
        node[leaf] = value
    return {**arrays, "meta": np.array(json.dumps(meta))}


BAD_FILES = {
    "format": (lambda a: _with_meta(a, format="other-1"), "format 'other-1'"),
    "activation": (lambda a: _with_meta(a, network__activation="tanh"), "activation = 'tanh'"),
    "head": (lambda a: _with_meta(a, network__head={"type": "quantile"}), "head.type = 'quantile'"),
    "missing-array": (lambda a: {k: v for k, v in a.items() if k != "layer1/w"}, "lacks array 'layer1/w'"),
    "float64": (lambda a: {**a, "layer0/b": a["layer0/b"].astype(np.float64)}, "layer0/b is"),
    "extra-array": (lambda a: {**a, "layer9/w": a["layer0/w"]}, "does not use: layer9/w"),
    "no-meta": (lambda a: {k: v for k, v in a.items() if k != "meta"}, "no `meta`"),
    "branch-on-q": (lambda a: _with_meta(a, network__branch_layer=1), "network.branch_layer = 1"),
    "actor-on-discrete": (lambda a: _with_meta(a, network__head={"type": "actor"}),
                          "action.type = 'discrete' with head 'actor'"),
}
BAD_ACTOR_FILES = {
    "bounds": (lambda a: _with_meta(a, action__low=[-1.0]), "action.low / action.high"),
    "low-above-high": (lambda a: _with_meta(a, action__low=[-1.0, 3.0]), "action.low / action.high"),
    "missing-branch-array": (lambda a: {k: v for k, v in a.items() if k != "branch1/layer4/w"},
                             "lacks array 'branch1/layer4/w'"),
    "extra-branch": (lambda a: {**a, "branch2/layer4/w": a["branch1/layer4/w"]}, "does not use: branch2/layer4/w"),
    "branch-too-deep": (lambda a: _with_meta(a, network__branch_layer=5), "network.branch_layer = 5"),
}


@pytest.mark.parametrize("case", list(BAD_FILES))
def test_a_malformed_policy_file_is_refused_naming_the_problem(cartpole_run, tmp_path, case):
    edit, words = BAD_FILES[case]
    path = tmp_path / "bad.npz"
    np.savez(path, **edit(_arrays(cartpole_run.exported)))
    with pytest.raises(PolicyFileError, match=re.escape(words)):
        Policy.load(path)


@pytest.mark.parametrize("exported_actor", ["actor_branched_layer_norm"], indirect=True)
@pytest.mark.parametrize("case", list(BAD_ACTOR_FILES))
def test_a_malformed_actor_file_is_refused_naming_the_problem(exported_actor, tmp_path, case):
    edit, words = BAD_ACTOR_FILES[case]
    path = tmp_path / "bad.npz"
    np.savez(path, **edit(_arrays(exported_actor.path)))
    with pytest.raises(PolicyFileError, match=re.escape(words)):
        Policy.load(path)


def test_a_pickled_or_non_npz_file_is_refused(tmp_path):
    np.save(tmp_path / "obj.npy", np.array([{"w": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(PolicyFileError, match="corrupt or not an .npz"):
        Policy.load(tmp_path / "obj.npy")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(PolicyFileError, match="corrupt or not an .npz"):
        Policy.load(tmp_path / "junk.npz")
    with pytest.raises(PolicyFileError, match="does not exist"):
        Policy.load(tmp_path / "gone.npz")


# ---- the command line ------------------------------------------------------------------------


@pytest.mark.parametrize("which", ["cartpole_run", "committed_panda_result"])
def test_cli_export_of_a_run_acts_as_the_greedy_policy(tmp_path, cartpole_run, which):
    run_dir = cartpole_run.dir if which == "cartpole_run" else RESULTS_DIR
    out = tmp_path / "policy.npz"
    result = call("export", str(run_dir), "--out", str(out))
    assert result.rc == 0, result.stderr
    assert json.loads(result.stdout)["out"] == str(out)
    policy = Policy.load(out)
    cfg, trainer, agent_state = run.load_policy(run_dir)
    assert policy.meta["config"] == json.loads(json.dumps(config.to_dict(cfg)))
    assert policy.meta["env"]["name"] == cfg.env.name and policy.meta["env"]["params"] == cfg.env_params
    obs = np.random.default_rng(1).standard_normal((NUM_OBS, policy.obs_dim)).astype(np.float32)
    q_jax, greedy_jax = q_and_greedy(trainer.agent, agent_state, obs)
    np.testing.assert_allclose(policy.q_values(obs), q_jax, rtol=0, atol=Q_ATOL)
    assert_same_greedy_actions(policy.act(obs), q_jax, greedy_jax)


def test_cli_export_overwrites_an_existing_file_and_leaves_no_temporary(tmp_path, cartpole_run):
    out = tmp_path / "policy.npz"
    out.write_bytes(b"old")
    assert call("export", str(cartpole_run.dir), "--out", str(out)).rc == 0
    Policy.load(out)
    assert [p.name for p in tmp_path.iterdir()] == ["policy.npz"]


def test_cli_export_of_a_missing_run_dir_exits_2(tmp_path):
    assert_one_line_error(call("export", str(tmp_path / "gone"), "--out", str(tmp_path / "p.npz")),
                          "not a run directory")
    assert list(tmp_path.iterdir()) == []


def test_cli_export_of_a_run_without_policy_file_exits_2(tmp_path, cartpole_run):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / run.CONFIG_FILE).write_text((cartpole_run.dir / run.CONFIG_FILE).read_text())
    assert_one_line_error(call("export", str(tmp_path / "run"), "--out", str(tmp_path / "p.npz")),
                          run.POLICY_FILE, "does not exist")
    assert not (tmp_path / "p.npz").exists()


def test_cli_export_into_a_missing_directory_exits_2_naming_it(tmp_path, cartpole_run):
    out = tmp_path / "nowhere" / "p.npz"
    assert_one_line_error(call("export", str(cartpole_run.dir), "--out", str(out)), str(out.parent),
                          "does not exist")
    assert not out.parent.exists()


def test_cli_export_onto_a_directory_exits_2(tmp_path, cartpole_run):
    assert_one_line_error(call("export", str(cartpole_run.dir), "--out", str(tmp_path)), "is a directory")
    assert list(tmp_path.iterdir()) == []


def test_cli_export_without_out_is_a_usage_error(cartpole_run):
    with pytest.raises(SystemExit) as stop, contextlib.redirect_stderr(io.StringIO()):
        cli.main(["export", str(cartpole_run.dir)])
    assert stop.value.code == 2
