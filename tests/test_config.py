"""Experiment config: TOML loading, `--set` overrides, validation messages, the TOML round trip."""

from __future__ import annotations

import dataclasses
import re
import tomllib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jaxrl_robots import config, run
from jaxrl_robots.config import Config, ConfigError

TINY_TOML = """
[env]
name = "panda_reach"

[env.params]
tolerance_m = 0.05

[agent]
hidden = [16, 8]
loss = "mse"
lr = 3e-4

[dqn]
double = false

[replay]
kind = "uniform"
capacity = 2000
batch_size = 32

[train]
seed = 7
num_envs = 8
total_env_steps = 1600
chunk_env_steps = 800
learning_starts = 400
"""


def write(tmp_path, text: str, name: str = "exp.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


# ---- loading and overrides ---------------------------------------------------------------


def test_load_without_a_file_gives_the_defaults():
    assert config.load() == Config()


def test_load_reads_every_section_and_keeps_defaults_elsewhere(tmp_path):
    cfg = config.load(write(tmp_path, TINY_TOML))
    assert cfg.env.name == "panda_reach"
    assert cfg.env_params == {"tolerance_m": 0.05}
    assert cfg.agent.hidden == (16, 8) and cfg.dqn.double is False and cfg.agent.loss == "mse"
    assert cfg.agent.lr == 3e-4
    assert cfg.replay == config.ReplayConfig(kind="uniform", capacity=2000, batch_size=32)
    assert (cfg.train.seed, cfg.train.num_envs, cfg.train.chunk_env_steps) == (7, 8, 800)
    assert cfg.agent.gamma == config.AgentConfig().gamma
    assert cfg.explore == config.ExploreConfig() and cfg.eval == config.EvalConfig()


def test_derived_numbers_are_properties_not_fields(tmp_path):
    t = config.load(write(tmp_path, TINY_TOML)).train
    assert (t.iterations, t.chunk_iterations, t.num_chunks) == (200, 100, 2)
    assert "num_chunks" not in {f.name for f in dataclasses.fields(t)}


def test_int_is_accepted_for_a_float_field_and_stored_as_float():
    lr = config.load(None, ["agent.lr=1"]).agent.lr
    assert lr == 1.0 and type(lr) is float


@pytest.mark.parametrize(
    ("override", "section", "field", "expected"),
    [
        ("agent.lr=2.5e-4", "agent", "lr", 2.5e-4),
        ("train.seed=12", "train", "seed", 12),
        ("dqn.double=false", "dqn", "double", False),
        ("agent.layer_norm=true", "agent", "layer_norm", True),
        ("agent.hidden=[32, 16]", "agent", "hidden", (32, 16)),
        ("agent.loss=mse", "agent", "loss", "mse"),  # a bare word is read as a string
        ('agent.loss="mse"', "agent", "loss", "mse"),  # so is a quoted TOML string
        ("replay.kind = uniform", "replay", "kind", "uniform"),  # spaces around '=' are fine
    ],
)
def test_set_override_parses_value_as_toml(override, section, field, expected):
    value = getattr(getattr(config.load(None, [override]), section), field)
    assert value == expected and type(value) is type(expected)


def test_set_overrides_win_over_the_file_and_later_ones_win(tmp_path):
    cfg = config.load(write(tmp_path, TINY_TOML), ["train.seed=1", "agent.lr=0.01", "train.seed=2"])
    assert cfg.train.seed == 2 and cfg.agent.lr == 0.01
    assert cfg.agent.hidden == (16, 8)  # untouched fields keep the file's values


def test_set_env_params_adds_to_the_file_table(tmp_path):
    cfg = config.load(write(tmp_path, TINY_TOML), ["env.params.timeout_steps=50", "env.params.tolerance_m=0.03"])
    assert cfg.env_params == {"timeout_steps": 50, "tolerance_m": 0.03}


def test_check_params_lay_over_the_env_params_for_the_check_only(tmp_path):
    cfg = config.load(write(tmp_path, TINY_TOML), ["env.check_params.tolerance_m=0.01", "env.check_params.seed=3"])
    assert cfg.env_params == {"tolerance_m": 0.05}  # training's settings are the file's
    assert cfg.check_env_params == {"tolerance_m": 0.01, "seed": 3}
    assert config.load(write(tmp_path, TINY_TOML)).check_env_params == cfg.env_params
    assert roundtrip(tmp_path, cfg) == cfg
    assert "[env.check_params]\nseed = 3\ntolerance_m = 0.01\n" in run.dump_toml(cfg)


def test_env_params_are_stored_sorted_so_order_does_not_matter():
    a = config.load(None, ["env.params.tolerance_m=0.03", "env.params.timeout_steps=50"])
    b = config.load(None, ["env.params.timeout_steps=50", "env.params.tolerance_m=0.03"])
    assert a == b and a.env.params == (("timeout_steps", 50), ("tolerance_m", 0.03))


def test_replace_changes_one_field_and_validates():
    cfg = config.replace(Config(), train={"seed": 3})
    assert cfg.train.seed == 3 and cfg.agent == Config().agent
    with pytest.raises(ConfigError, match=r"agent\.lr"):
        config.replace(cfg, agent={"lr": -1.0})


# ---- every bad input names its field -----------------------------------------------------

BAD_OVERRIDES = [
    # unknown section / field
    ("optimizer.lr=0.1", "optimizer", "unknown section"),
    ("agent.learning_rate=0.1", "agent.learning_rate", "unknown field"),
    ("train.foo=1", "train.foo", "unknown field"),
    # wrong type
    ("train.num_envs=abc", "train.num_envs", "integer"),
    ("train.num_envs=8.0", "train.num_envs", "integer"),
    ("train.seed=1.5", "train.seed", "integer"),
    ("train.seed=true", "train.seed", "integer"),
    ("agent.lr=true", "agent.lr", "number"),
    ("agent.lr=fast", "agent.lr", "number"),
    ("dqn.double=1", "dqn.double", "true or false"),
    ("dqn.double=yes", "dqn.double", "true or false"),
    ("agent.loss=1", "agent.loss", "string"),
    ("agent.hidden=16", "agent.hidden", "list of integers"),
    ("agent.hidden=[16.0]", "agent.hidden", "list of integers"),
    ("agent.hidden=[true]", "agent.hidden", "list of integers"),
    ("env.params=3", "env.params", "table"),
    # out of range
    ("agent.lr=-1e-3", "agent.lr", "> 0"),
    ("agent.lr=0", "agent.lr", "> 0"),
    ("agent.lr=nan", "agent.lr", "> 0"),
    ("agent.gamma=1.5", "agent.gamma", "[0, 1]"),
    ("ddpg.actor_preact_l2=-0.1", "ddpg.actor_preact_l2", ">= 0"),
    ("agent.hidden=[]", "agent.hidden", "positive widths"),
    ("agent.hidden=[16, 0]", "agent.hidden", "positive widths"),
    ("replay.capacity=16", "replay.capacity", "replay.batch_size (256)"),
    ("train.chunk_env_steps=1000", "train.chunk_env_steps", "multiple of train.num_envs (64)"),
    ("train.total_env_steps=200000", "train.total_env_steps", "multiple of train.chunk_env_steps"),
    ("explore.eps_end=-0.1", "explore.eps_end", "[0, 1]"),
    ("eval.episodes=0", "eval.episodes", ">= 1"),
    ("agent.num_atoms=1", "agent.num_atoms", ">= 2"),
    ("agent.v_max=-20", "agent.v_max", "> agent.v_min"),
    ("replay.alpha=-0.5", "replay.alpha", ">= 0"),
    ("replay.beta_start=1.5", "replay.beta_start", "[0, 1]"),
    ("replay.priority_eps=0", "replay.priority_eps", "> 0"),
    ("eval.envs=3", "eval.envs", "divisor of eval.episodes (100)"),
    ("explore.ou_theta=0", "explore.ou_theta", "(0, 1]"),
    ("explore.noise=ou", "explore.noise", "DQN explores by epsilon"),
    ("explore.noise=sinusoid", "explore.noise", "DQN explores by epsilon"),
    ("explore.noise=pink", "explore.noise", "'gaussian', 'ou', 'sinusoid'"),
    ("explore.sinusoid_dt=0", "explore.sinusoid_dt", "> 0"),
    ("explore.sinusoid_p_min=1.5", "explore.sinusoid_p_min", "[0, 1]"),
    ("explore.sinusoid_decay_episodes=0", "explore.sinusoid_decay_episodes", ">= 1"),
    ("ddpg.actor_hidden=[8, 0]", "ddpg.actor_hidden", "positive widths"),
    ("ddpg.critic_hidden=[0]", "ddpg.critic_hidden", "positive widths"),
    ("ddpg.actor_branch_layer=4", "ddpg.actor_branch_layer", "in [0, 3]"),
    ("ddpg.actor_branch_layer=-1", "ddpg.actor_branch_layer", "in [0, 3]"),
    ("imitation.steps=-1", "imitation.steps", ">= 0"),
    ("imitation.steps=1.5", "imitation.steps", "integer"),
    ("imitation.rollout_steps=0", "imitation.rollout_steps", ">= 1"),
    ("imitation.batch_size=0", "imitation.batch_size", "in [1, imitation.rollout_steps * train.num_envs] (64000)"),
    ("imitation.lr=0", "imitation.lr", "> 0"),
    ("imitation.lr=nan", "imitation.lr", "> 0"),
    ("imitation.teacher=hand", "imitation.teacher", "unknown field"),
    ("imitation.margin_weight=-1", "imitation.margin_weight", ">= 0 (0 = off)"),
    ("imitation.margin=0", "imitation.margin", "> 0"),
    # not one of the choices
    ("agent.loss=l1", "agent.loss", "'huber', 'mse'"),
    ("agent.algo=ppo", "agent.algo", "'dqn'"),
    ("replay.kind=ranked", "replay.kind", "'uniform', 'two_bucket', 'prioritized'"),
    ("agent.target_update=slow", "agent.target_update", "'hard', 'soft'"),
]


@pytest.mark.parametrize(("override", "field", "allowed"), BAD_OVERRIDES, ids=[b[0] for b in BAD_OVERRIDES])
def test_bad_override_raises_config_error_naming_field(override, field, allowed):
    with pytest.raises(ConfigError) as err:
        config.load(None, [override])
    message = str(err.value)
    assert message.startswith(field), message
    assert allowed in message, message
    assert "\n" not in message


def test_actor_and_critic_widths_default_to_hidden_and_the_branch_fits_the_actor():
    cfg = config.load(None, ["agent.algo=ddpg", "agent.hidden=[32, 32]"])
    assert (cfg.ddpg.actor_widths(cfg.agent), cfg.ddpg.critic_widths(cfg.agent)) == ((32, 32), (32, 32))
    assert (cfg.ddpg.actor_branch_layer, cfg.ddpg.actor_layer_norm) == (0, False)
    cfg = config.load(None, ["agent.algo=ddpg", "agent.hidden=[32, 32]", "ddpg.actor_hidden=[8, 8, 8, 4]",
                             "ddpg.critic_hidden=[16, 16, 16, 16, 16]", "ddpg.actor_branch_layer=4"])
    assert (cfg.ddpg.actor_widths(cfg.agent), cfg.ddpg.critic_widths(cfg.agent)) == ((8, 8, 8, 4), (16,) * 5)
    with pytest.raises(ConfigError, match=r"^ddpg.actor_branch_layer = 3: must be in \[0, 2\]"):
        config.load(None, ["agent.algo=ddpg", "ddpg.actor_hidden=[8, 8]", "ddpg.actor_branch_layer=3"])


@pytest.mark.parametrize("other", ["dqn.distributional=true", "agent.obs_features=4", "agent.algo=ddpg"])
def test_dueling_refuses_c51_and_hidden_features(other):
    with pytest.raises(ConfigError, match=r"^dqn.dueling = true: must be false"):
        config.load(None, ["dqn.dueling=true", other])
    assert config.load(None, ["dqn.dueling=true"]).dqn.dueling


def test_imitation_needs_a_q_learner():
    with pytest.raises(ConfigError, match=r'^imitation.steps = 100: must be 0 unless agent.algo = "dqn"'):
        config.load(None, ["agent.algo=ddpg", "imitation.steps=100"])
    assert config.load(None, ["agent.algo=ddpg"]).imitation.steps == 0


@pytest.mark.parametrize(("other", "allowed"), [
    ("agent.algo=ddpg", '0 unless agent.algo = "dqn"'),
    ("agent.obs_features=4", "0 when agent.obs_features is set"),
])
def test_margin_loss_needs_a_q_learner_that_reads_the_whole_observation(other, allowed):
    with pytest.raises(ConfigError, match=r"^imitation.margin_weight = 1.0: must be ") as err:
        config.load(None, [other, "imitation.margin_weight=1.0"])
    assert allowed in str(err.value)
    assert config.load(None, ["imitation.margin_weight=1.0"]).imitation.margin_weight == 1.0


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("[trainer]\nseed = 1\n", "trainer"),
        ("[agent]\nlearning_rate = 0.1\n", "agent.learning_rate"),
        ('[train]\nseed = "zero"\n', "train.seed"),
        ("[train]\nnum_envs = 8.0\n", "train.num_envs"),
        ("[agent]\nlr = true\n", "agent.lr"),
        ("[agent]\nlr = -0.5\n", "agent.lr"),
        ("[replay]\ncapacity = 100\nbatch_size = 128\n", "replay.capacity"),
        ("[train]\nnum_envs = 8\nchunk_env_steps = 804\n", "train.chunk_env_steps"),
        ('[agent]\nloss = "l2"\n', "agent.loss"),
        ("agent = 3\n", "agent"),
    ],
)
def test_bad_toml_file_raises_config_error_naming_field(tmp_path, text, field):
    with pytest.raises(ConfigError) as err:
        config.load(write(tmp_path, text))
    assert str(err.value).startswith(field), str(err.value)


MOVED = sorted(config.MOVED.items())


@pytest.mark.parametrize(("old", "new"), MOVED, ids=[old for old, _ in MOVED])
def test_a_field_in_its_old_section_names_the_section_it_moved_to(tmp_path, old, new):
    value = config.to_dict(Config())[new.split(".")[0]][new.split(".")[1]]
    text = f"[agent]\n{old.split('.')[1]} = {config._toml_text(value).replace('(', '[').replace(')', ']')}\n"
    for load in (lambda: config.load(None, [f"{old}={value}"]), lambda: config.load(write(tmp_path, text))):
        with pytest.raises(ConfigError, match=rf"^{re.escape(old)}: moved to {re.escape(new)}$"):
            load()
    assert new.split(".")[0] in ("dqn", "ddpg")


def test_the_agent_options_are_split_by_agent():
    common = {f.name for f in dataclasses.fields(config.AgentConfig)}
    assert common == {"algo", "hidden", "layer_norm", "loss", "huber_delta", "lr", "gamma", "max_grad_norm",
                      "target_update", "target_period", "tau", "obs_features", "num_atoms", "v_min", "v_max"}
    assert {f.name for f in dataclasses.fields(config.DQNConfig)} == {
        "double", "dueling", "distributional", "advantage_alpha", "action_mask"}
    assert not common & {f.name for f in dataclasses.fields(config.DDPGConfig)}
    with pytest.raises(ConfigError, match=r"^agent\.shaping: unknown field"):
        config.load(None, ["agent.shaping=0.0"])


def test_a_fields_declaration_carries_its_range_and_whether_it_is_traced():
    lr = {f.name: f for f in dataclasses.fields(config.AgentConfig)}["lr"]
    assert lr.default == 1e-3 and lr.metadata["traced"] and lr.metadata["check"].allowed == "> 0"
    assert not lr.metadata["check"].ok(0.0) and lr.metadata["check"].ok(1e-9)
    alpha = {f.name: f for f in dataclasses.fields(config.DQNConfig)}["advantage_alpha"]
    assert not alpha.metadata["traced"] and alpha.metadata["check"].allowed == "in [0, 1) (0 = off)"
    assert [alpha.metadata["check"].ok(v) for v in (-0.1, 0.0, 0.99, 1.0)] == [False, True, True, False]
    cfg = dataclasses.replace(Config(), ddpg=dataclasses.replace(Config().ddpg, actor_lr=-1.0))
    assert config._range_errors(cfg) == ["ddpg.actor_lr = -1.0: must be > 0"]


def test_set_env_param_over_a_non_table_env_params_raises_config_error(tmp_path):
    with pytest.raises(ConfigError, match=r"^env\.params: must be a table"):
        config.load(write(tmp_path, "[env]\nparams = 3\n"), ["env.params.tolerance_m=0.05"])


def test_range_message_gives_the_value_and_the_allowed_range():
    with pytest.raises(ConfigError) as err:
        config.load(None, ["replay.batch_size=64", "replay.capacity=10"])
    assert str(err.value) == "replay.capacity = 10: must be >= replay.batch_size (64)"


def test_capacity_equal_to_batch_size_is_allowed():
    assert config.load(None, ["replay.batch_size=64", "replay.capacity=64"]).replay.capacity == 64


def test_chunk_multiple_of_num_envs_is_allowed_and_one_env_off_is_not():
    assert config.load(None, ["train.num_envs=8", "train.chunk_env_steps=800", "train.total_env_steps=1600"])
    with pytest.raises(ConfigError, match=r"^train\.chunk_env_steps = 801"):
        config.load(None, ["train.num_envs=8", "train.chunk_env_steps=801"])


def test_missing_file_and_invalid_toml_raise_config_error(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        config.load(tmp_path / "nope.toml")
    with pytest.raises(ConfigError, match="not valid TOML"):
        config.load(write(tmp_path, "[agent\nlr = 1\n"))


@pytest.mark.parametrize("override", ["agent.lr", "lr=0.1", "a.b.c=1", "agent.params.x=1"])
def test_malformed_override_raises_config_error(override):
    with pytest.raises(ConfigError, match="--set"):
        config.load(None, [override])


# ---- TOML round trip ---------------------------------------------------------------------


def roundtrip(tmp_path, cfg: Config) -> Config:
    path = tmp_path / "config.toml"
    path.write_text(run.dump_toml(cfg))
    return config.load(path)


def test_dump_toml_round_trips_the_defaults(tmp_path):
    assert roundtrip(tmp_path, Config()) == Config()


def test_dump_toml_round_trips_a_loaded_file(tmp_path):
    cfg = config.load(write(tmp_path, TINY_TOML, "in.toml"))
    back = roundtrip(tmp_path, cfg)
    assert back == cfg
    assert back.env.params == (("tolerance_m", 0.05),)


@pytest.mark.parametrize(
    "name", ['quote"d', "back\\slash", "new\nline\ttab", "del\x7f", "bell\x07", "é ü", "robot \U0001F916"]
)
def test_dump_toml_escapes_strings_toml_cannot_hold_raw(tmp_path, name):
    cfg = config.replace(Config(), env={"name": name})
    assert roundtrip(tmp_path, cfg).env.name == name


positive_floats = st.floats(min_value=1e-12, max_value=1e6, allow_nan=False, allow_infinity=False)
env_param_values = st.one_of(
    st.integers(-(2**40), 2**40), st.floats(allow_nan=False), st.booleans(), st.text(max_size=8)
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    lr=positive_floats,
    gamma=st.floats(0.0, 1.0),
    double=st.booleans(),
    loss=st.sampled_from(config.CHOICES["agent.loss"]),
    hidden=st.lists(st.integers(1, 4096), min_size=1, max_size=4),
    seed=st.integers(0, 2**62),
    name=st.text(max_size=12),  # not validated by config; must still survive the file
    params=st.dictionaries(st.from_regex(r"[a-z_][a-z0-9_]{0,10}", fullmatch=True), env_param_values, max_size=3),
    check_params=st.dictionaries(st.from_regex(r"[a-z_][a-z0-9_]{0,10}", fullmatch=True), env_param_values,
                                 max_size=2),
)
def test_dump_toml_round_trip_is_exact(tmp_path, lr, gamma, double, loss, hidden, seed, name, params, check_params):
    cfg = config.replace(
        Config(),
        env={"name": name, "params": params, "check_params": check_params},
        agent={"lr": lr, "gamma": gamma, "loss": loss, "hidden": hidden},
        dqn={"double": double},
        train={"seed": seed},
    )
    assert roundtrip(tmp_path, cfg) == cfg


# ---- env names and settings are checked when the run is built ----------------------------


def test_unknown_env_name_raises_config_error_through_build():
    with pytest.raises(ConfigError, match=r"env\.name = 'panda_fly'.*panda_reach"):
        run.build(config.load(None, ["env.name=panda_fly"]))


def test_unknown_env_param_raises_config_error_through_build():
    with pytest.raises(ConfigError, match=r"^env\.params\.wingspan: unknown setting"):
        run.build(config.load(None, ["env.params.wingspan=2.0"]))


def test_a_bad_check_param_names_the_check_table_through_build():
    with pytest.raises(ConfigError, match=r"^env\.check_params\.wingspan: unknown setting"):
        run.build(config.load(None, ["env.check_params.wingspan=2.0"]))
    # A check setting at odds with a training one: each named by the table it is in.
    cfg = config.load(None, ["env.name=spherical", "env.params.curve_bank=64", "env.params.polygon_share=0.25",
                             "env.check_params.curve_bank=0"])
    message = r"^env\.params\.polygon_share = 0\.25 needs env\.check_params\.curve_bank > 0"
    with pytest.raises(ConfigError, match=message):
        run.build(cfg)


def test_an_empty_check_table_is_left_out_of_the_file():
    assert "check_params" not in run.dump_toml(Config())


@pytest.mark.parametrize(
    ("override", "match"),
    [("env.params.timeout_steps=1.5", "must be an integer"), ("env.params.tolerance_m=wide", "must be a number")],
)
def test_wrong_type_env_param_raises_config_error_through_build(override, match):
    with pytest.raises(ConfigError, match=rf"^env\.params\.\w+ = .*{match}"):
        run.build(config.load(None, [override]))


def test_stop_criteria_are_either_of_success_and_return():
    never = config.load(None).train
    assert not never.has_stop and not never.reached_stop(1.0, 1e30)
    by_return = config.load(None, ["train.stop_return=-99"]).train
    assert by_return.has_stop
    assert by_return.reached_stop(0.0, -99.0) and not by_return.reached_stop(1.0, -99.5)
    both = config.load(None, ["train.stop_return=-99", "train.stop_success=0.9"]).train
    assert both.reached_stop(0.9, -500.0) and both.reached_stop(0.0, -50.0) and not both.reached_stop(0.8, -100.0)


def test_stop_criteria_compare_at_the_metrics_float32_precision():
    # 98 of 100 episodes as the program's mean computes it, below the 0.98 asked for as a float64.
    rate, rate_97 = np.float32(98) * np.float32(0.01), np.float32(97) * np.float32(0.01)
    assert float(rate) == 0.9799999594688416
    assert config.load(None, ["train.stop_success=0.98"]).train.reached_stop(rate, 0.0)
    assert not config.load(None, ["train.stop_success=0.98"]).train.reached_stop(rate_97, 0.0)
    mean_return = np.float32(-150.3)  # -150.30000305 as a float64
    assert config.load(None, ["train.stop_return=-150.3"]).train.reached_stop(0.0, mean_return)
    assert not config.load(None, ["train.stop_return=-150.3"]).train.reached_stop(0.0, np.float32(-150.31))


def test_stop_return_minus_inf_round_trips_through_toml():
    from jaxrl_robots import run

    cfg = config.load(None)
    assert "stop_return = -inf" in run.dump_toml(cfg)
    assert config.from_dict(tomllib.loads(run.dump_toml(cfg))) == cfg
