"""`jaxrl-robots sweep` and `jaxrl_robots.sweep` on one tiny CartPole config: 3 seeds x 2 learning rates.

Each program compiles once. In this process: the 6-member sweep on one device (the library call
and the CLI share it through a persistent compilation cache) and one single `train` run (whose
programs the keep-best test's run loads from that cache: the two configs differ only in traced
values and in what the host does between chunks). In subprocesses, started before this process
compiles so that they compile alongside it: the same sweep sharded over 4 forced host devices
(padded to 8 members), the same sweep through the CLI on two processes of 2 devices each, joined by
`jax.distributed` over localhost with the gloo CPU collectives (padded as well), and a process
whose peer never joins. Everything else reuses these runs or fails before compiling.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import jax
import numpy as np
import pytest

from jaxrl_robots import checkpoint, config, run, sweep
from jaxrl_robots.run import build

from helpers import call, forced_devices_env

pytestmark = pytest.mark.usefixtures("jax_cache_dir")

# Two chunks, the second one learning. The shapes and static fields of the keep-best test's config.
TINY_TOML = """
[env]
name = "cartpole"

[agent]
hidden = [16]

[replay]
capacity = 2000
batch_size = 32

[train]
num_envs = 8
total_env_steps = 800
chunk_env_steps = 400
learning_starts = 400
eval_envs = 2
eval_episodes = 1
"""
NUM_SEEDS = 3
LRS = (1e-3, 3e-3)
GRID_ARGS = ("--seeds", str(NUM_SEEDS), "--grid", "agent.lr=" + ",".join(map(str, LRS)))
NUM_MEMBERS = NUM_SEEDS * len(LRS)
ATOL = 1e-5
SUBPROCESS_TIMEOUT_S = 300
RUN_TIMING = {"chunk_s", "iterations_s", "wall_s"}  # of a run's metrics rows, not of a sweep's
OUT_FILES = {"config.toml", "members.json", "aggregate.json", "metrics.json", "summary.json", "sweep.png",
             "sensitivity.png", "members"}

# The sharded sweep in a fresh interpreter: the device count is fixed when JAX starts.
SHARDED_SCRIPT = """
import sys
import jax
import numpy as np
from jax import monitoring
from jaxrl_robots import config, sweep
from jaxrl_robots.run import build

compiled = []  # the name of every program XLA compiles
monitoring.register_event_duration_secs_listener(
    lambda event, _s, fun_name=None, **_: compiled.append(fun_name)
    if event == "/jax/core/compile/backend_compile_duration" else None)
toml, num_seeds, lrs, out = sys.argv[1], int(sys.argv[2]), [float(v) for v in sys.argv[3].split(",")], sys.argv[4]
cfg = config.load(toml)
trainer, hparams = build(cfg)
members = sweep.members(cfg, range(num_seeds), {"agent.lr": lrs})
result = sweep.run_sweep(trainer, *sweep.stack_inputs(cfg, hparams, members))
params = {f"param_{i}": x for i, x in enumerate(jax.tree.leaves(result.params))}
metrics = {f"metric_{k}": v for k, v in result.metrics.items()}
np.savez(out, num_devices=result.num_devices, num_padded=result.num_padded, **params, **metrics,
         init_compiles=compiled.count("jit(init_members)"), chunk_compiles=compiled.count("jit(chunk_members)"))
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait(proc: subprocess.Popen, timeout: float = SUBPROCESS_TIMEOUT_S) -> SimpleNamespace:
    try:
        stdout, stderr = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        stdout, stderr = proc.communicate()
    return SimpleNamespace(rc=proc.returncode, stdout=stdout, stderr=stderr)


def assert_metrics_close(got: dict, want: dict) -> None:
    assert set(got) == set(want)
    for name in want:
        np.testing.assert_allclose(np.asarray(got[name]), np.asarray(want[name]), atol=ATOL, rtol=ATOL, err_msg=name)


# ---- fixtures: every compiled program of the file ---------------------------------------------


@pytest.fixture(scope="module")
def tiny_toml(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("exp") / "tiny.toml"
    path.write_text(TINY_TOML, encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def background(tmp_path_factory, tiny_toml):
    """The sharded sweep (4 devices), the two-process CLI sweep (2 x 2 devices) and a process of two
    whose peer never joins, started now."""
    root = tmp_path_factory.mktemp("background")
    lrs = ",".join(map(str, LRS))
    pipes = dict(stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    sharded = subprocess.Popen([sys.executable, "-c", SHARDED_SCRIPT, str(tiny_toml), str(NUM_SEEDS), lrs,
                                str(root / "sharded.npz")], env=forced_devices_env(4), **pipes)
    coordinator = f"127.0.0.1:{free_port()}"
    hosts = [
        subprocess.Popen([sys.executable, "-m", "jaxrl_robots.cli", "sweep", str(tiny_toml), *GRID_ARGS,
                          "--out", str(root / f"hosts_out_{i}"), "--coordinator", coordinator,
                          "--num-processes", "2", "--process-id", str(i), "--timeout", "120"],
                         env=forced_devices_env(2), **pipes)
        for i in range(2)
    ]
    # Process 0 of 2 alone: it waits out its --timeout while the others compile.
    lonely = subprocess.Popen([sys.executable, "-m", "jaxrl_robots.cli", "sweep", str(tiny_toml), "--seeds", "1",
                               "--out", str(root / "lonely_out"), "--coordinator", f"127.0.0.1:{free_port()}",
                               "--num-processes", "2", "--process-id", "0", "--timeout", "2"],
                              env=forced_devices_env(1), **pipes)
    yield SimpleNamespace(root=root, sharded=sharded, hosts=hosts, lonely=lonely)
    for proc in (sharded, *hosts, lonely):
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


@pytest.fixture(scope="module")
def tiny(tiny_toml) -> SimpleNamespace:
    cfg = config.load(tiny_toml)
    trainer, hparams = build(cfg)
    members = sweep.members(cfg, range(NUM_SEEDS), {"agent.lr": list(LRS)})
    return SimpleNamespace(cfg=cfg, trainer=trainer, hparams=hparams, members=members)


@pytest.fixture(scope="module")
def unsharded(tiny, background, jax_cache_dir) -> sweep.SweepResult:
    """The 6 members as one program on one device."""
    del background  # started first, so the subprocesses compile while this process does
    keys, hparams = sweep.stack_inputs(tiny.cfg, tiny.hparams, tiny.members)
    with run.compilation_cache_at(jax_cache_dir):  # both programs, for the CLI's sweep
        return sweep.run_sweep(tiny.trainer, keys, hparams, mesh=sweep.member_mesh(jax.devices()[:1]))


@pytest.fixture(scope="module")
def cli_sweep(tmp_path_factory, tiny_toml, unsharded) -> SimpleNamespace:
    """`jaxrl-robots sweep` of the same members (the program comes from the compilation cache)."""
    del unsharded
    out = tmp_path_factory.mktemp("cli") / "sweep"
    result = call("sweep", str(tiny_toml), *GRID_ARGS, "--out", str(out))
    assert result.rc == 0, result.stderr
    read = lambda name: json.loads((out / name).read_text(encoding="utf-8"))  # noqa: E731
    return SimpleNamespace(dir=out, members=read("members.json"), aggregate=read("aggregate.json"),
                           metrics=read("metrics.json"), summary=read("summary.json"), **vars(result))


# ---- pure pieces: padding, statistics, the criterion ---------------------------------------------


def test_sensitivity_panels_put_each_swept_field_on_x():
    rows = [{"seed": seed, "values": {"agent.lr": lr, "agent.gamma": gamma},
             "final_eval_success_rate": 10 * lr + seed, "final_eval_mean_return": -gamma - seed}
            for lr in (1e-3, 1e-4) for gamma in (0.9, 0.99) for seed in (0, 1)]
    panels = sweep.sensitivity_panels(rows)
    assert [(p["field"], p["row"], p["col"]) for p in panels] == [
        ("agent.lr", 0, 0), ("agent.lr", 1, 0), ("agent.gamma", 0, 1), ("agent.gamma", 1, 1)]
    assert [p["log_x"] for p in panels] == [True, True, False, False]
    lr_success = panels[0]["series"]
    assert set(lr_success) == {"agent.gamma=0.9", "agent.gamma=0.99"}
    one_field = [{**r, "values": {"agent.lr": r["values"]["agent.lr"]}} for r in rows]
    assert set(sweep.sensitivity_panels(one_field)[0]["series"]) == {""}  # no other field: one unlabelled line
    xs, per_seed = lr_success["agent.gamma=0.9"]
    assert xs == [1e-4, 1e-3]  # sorted
    np.testing.assert_allclose(per_seed, [[1e-3, 1 + 1e-3], [1e-2, 1 + 1e-2]])
    xs, per_seed = panels[3]["series"]["agent.lr=0.001"]
    np.testing.assert_allclose(per_seed, [[-0.9, -1.9], [-0.99, -1.99]])
    seeds_only = [{**r, "values": {}} for r in rows]
    assert sweep.sensitivity_panels(seeds_only) == []


def test_num_padding_fills_the_last_device():
    assert [sweep.num_padding(k, 4) for k in (1, 4, 6, 8, 9)] == [3, 0, 2, 0, 3]
    assert sweep.num_padding(6, 1) == 0


def test_pad_members_repeats_the_last_member():
    tree = {"a": np.array([1.0, 2.0, 3.0]), "b": np.arange(6).reshape(3, 2)}
    padded = sweep.pad_members(tree, 2)
    np.testing.assert_array_equal(padded["a"], [1.0, 2.0, 3.0, 3.0, 3.0])
    np.testing.assert_array_equal(padded["b"], [[0, 1], [2, 3], [4, 5], [4, 5], [4, 5]])


def test_interquartile_mean_drops_a_quarter_at_each_end():
    assert sweep.interquartile_mean([10.0, 0.0, 2.0, 1.0]) == 1.5  # sorted 0 1 2 10 -> mean(1, 2)
    assert sweep.interquartile_mean([5.0, 1.0, 3.0]) == 3.0  # fewer than 4 values: the plain mean
    assert sweep.interquartile_mean([0, 1, 2, 3, 4, 5, 6, 100]) == 3.5  # drops 0, 1 and 6, 100


def test_bootstrap_interval_is_fixed_and_brackets_the_mean():
    x = [0.0, 0.0, 0.1, 0.2, 0.9]
    low, high = sweep.bootstrap_interval(x)
    assert (low, high) == sweep.bootstrap_interval(x)
    assert 0.0 <= low < np.mean(x) < high <= 0.9
    assert sweep.bootstrap_interval([0.25] * 4) == (0.25, 0.25)


def test_steps_to_criterion_is_the_first_chunk_reaching_it():
    env_steps = np.array([800.0, 1600.0, 2400.0, 3200.0])
    success = np.array([0.1, 0.6, 0.4, 0.9])
    assert sweep.steps_to_criterion(env_steps, success, 0.5) == 1600.0
    assert sweep.steps_to_criterion(env_steps, success, 0.9) == 3200.0
    assert sweep.steps_to_criterion(env_steps, success, 0.95) is None
    in_run = np.float32([97, 98, 99]) * np.float32(0.01)  # as the program's mean: 98 of 100 counts
    assert sweep.steps_to_criterion(env_steps[:3], in_run, 0.98) == 1600.0
    assert sweep.steps_to_criterion(env_steps, success, 0.0) is None  # criterion off


def test_aggregate_groups_members_by_grid_point():
    members = [sweep.Member(seed=s, values=(("agent.lr", lr),)) for lr in (0.1, 0.2) for s in range(2)]
    metrics = {
        "env_steps": np.tile([100.0, 200.0], (4, 1)),
        "eval_success_rate": np.array([[0.0, 0.5], [0.5, 1.0], [0.0, 0.0], [0.0, 0.25]]),
        "train_success_rate": np.zeros((4, 2)),
        "eval_mean_return": np.ones((4, 2)),
    }
    rows = sweep.member_rows(members, metrics, stop_success=0.5)
    assert [r["env_steps_to_criterion"] for r in rows] == [200.0, 100.0, None, None]
    first, second = sweep.aggregate(rows)
    assert first["values"] == {"agent.lr": 0.1} and first["seeds"] == [0, 1]
    assert first["final_eval_success_rate"]["mean"] == 0.75
    assert first["env_steps_to_criterion"]["reached"] == 2 and first["env_steps_to_criterion"]["mean"] == 150.0
    assert second["final_eval_success_rate"]["mean"] == 0.125
    assert second["env_steps_to_criterion"] == {"reached": 0, "n": 0, "mean": None, "iqm": None, "ci95": None}


# ---- refusals: before anything compiles --------------------------------------------------------


@pytest.mark.parametrize("grid", ["agent.target_period=100,200", "replay.capacity=1000,4000", "train.num_envs=4,8",
                                  "dqn.advantage_alpha=0,0.5", "ddpg.actor_lr=1e-3,1e-4", "explore.noise_std=0.1,0.2"])
def test_sweep_refuses_a_shape_or_code_path_field(tiny_toml, tmp_path, grid):
    # ddpg.actor_lr and explore.noise_std are traced, but DQN (the tiny config's agent) reads neither.
    result = call("sweep", str(tiny_toml), "--grid", grid, "--out", str(tmp_path / "out"))
    field = grid.split("=")[0]
    assert result.rc == 2
    assert result.stderr.count("\n") == 1 and result.stderr.startswith("jaxrl-robots: error: --grid " + field)
    assert "separate" in result.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("given", [("--coordinator", "127.0.0.1:1234"), ("--num-processes", "2", "--process-id", "0")])
def test_sweep_refuses_partial_multihost_flags(tiny_toml, tmp_path, given):
    result = call("sweep", str(tiny_toml), *given, "--out", str(tmp_path / "out"))
    assert result.rc == 2 and result.stderr.count("\n") == 1
    assert "together" in result.stderr and "missing" in result.stderr
    assert not (tmp_path / "out").exists()


def test_the_sweepable_fields_are_the_traced_ones_that_the_algo_reads():
    assert config.traced_fields("dqn") == {
        "agent.lr": "lr", "agent.gamma": "gamma", "agent.tau": "tau", "agent.obs_features": "obs_features",
        "explore.eps_start": "eps_start", "explore.eps_end": "eps_end", "explore.eps_decay_steps": "eps_decay_steps"}
    for algo in ("ddpg", "td3", "d4pg"):
        assert config.traced_fields(algo) == {
            "agent.lr": "lr", "agent.gamma": "gamma", "agent.tau": "tau", "agent.obs_features": "obs_features",
            "ddpg.actor_lr": "actor_lr", "ddpg.actor_preact_l2": "actor_preact_l2", "ddpg.target_noise": "target_noise",
            "ddpg.target_noise_clip": "target_noise_clip", "explore.noise_std": "noise_std"}


def test_a_grid_over_a_ddpg_section_field_reaches_each_members_hparams():
    cfg = config.load(None, ["env.name=pendulum", "agent.algo=td3", "ddpg.actor_lr=1e-3"])
    trainer, hparams = build(cfg)
    del trainer
    grid = sweep.members(cfg, [0, 1], {"ddpg.actor_lr": [1e-4, 3e-4], "agent.lr": [2e-3]})
    keys, stacked = sweep.stack_inputs(cfg, hparams, grid)
    assert keys.shape == (4,) and set(stacked.names) == set(config.traced_fields("td3").values())
    np.testing.assert_array_equal(stacked.actor_lr, np.float32([1e-4, 1e-4, 3e-4, 3e-4]))
    np.testing.assert_array_equal(stacked.lr, np.float32([2e-3] * 4))
    np.testing.assert_array_equal(stacked.noise_std, np.float32([cfg.explore.noise_std] * 4))
    assert sweep.member_config(cfg, grid[2]).ddpg.actor_lr == 3e-4


# ---- a member is a single run ------------------------------------------------------------------


def test_a_member_equals_a_single_train_run(tiny, unsharded, jax_cache_dir, tmp_path):
    i = 4  # seed 1 at the second learning rate: neither the first seed nor the first grid point
    member = tiny.members[i]
    assert (member.seed, member.values) == (1, (("agent.lr", LRS[1]),))
    cfg = config.replace(tiny.cfg, agent={"lr": LRS[1]}, train={"seed": member.seed})
    with run.compilation_cache_at(jax_cache_dir):  # every program, for the keep-best test's run
        run.train(cfg, tmp_path / "run", progress=False)
    rows = run.read_metrics(tmp_path / "run")
    assert [r["chunk"] for r in rows] == list(range(cfg.train.num_chunks))
    assert {k for r in rows for k in r} == {"chunk", *RUN_TIMING, *unsharded.metrics}
    assert_metrics_close({k: v[i] for k, v in unsharded.metrics.items()},
                         {k: [r[k] for r in rows] for k in unsharded.metrics})
    trainer, _ = build(cfg)
    params = checkpoint.load(tmp_path / "run" / run.POLICY_FILE, run.policy_template(trainer))  # the last chunk's
    for got, want in zip(jax.tree.leaves(unsharded.params), jax.tree.leaves(params), strict=True):
        np.testing.assert_allclose(got[i], np.asarray(want), atol=ATOL, rtol=ATOL)


def test_train_seeds_gives_each_seed_the_rows_of_its_member(tiny, unsharded):
    """`sweep.train_seeds` (the figure scripts' seeds of one config in one program): seeds 0 and 1
    at the first learning rate are members 0 and 1 of the sweep."""
    first_lr = (("agent.lr", LRS[0]),)
    assert [(m.seed, m.values) for m in tiny.members[:2]] == [(0, first_lr), (1, first_lr)]
    runs, wall = sweep.train_seeds(config.replace(tiny.cfg, agent={"lr": LRS[0]}), [0, 1])
    assert wall > 0 and len(runs) == 2
    for i, rows in enumerate(runs):
        assert len(rows) == tiny.cfg.train.num_chunks
        assert_metrics_close({k: [r[k] for r in rows] for k in rows[0]},
                             {k: v[i] for k, v in unsharded.metrics.items()})


def _inside(eqn):
    """Every equation of the jaxprs in `eqn`'s params (a loop's body, a cond's branches), at any depth."""
    for value in eqn.params.values():
        for sub in value if isinstance(value, tuple | list) else (value,):
            inner = getattr(sub, "jaxpr", sub)
            if hasattr(inner, "eqns"):
                yield from _eqns(inner)


def _eqns(jaxpr):
    """Every equation of `jaxpr`, at any depth."""
    for eqn in jaxpr.eqns:
        yield eqn
        yield from _inside(eqn)


def test_a_vmapped_chunk_skips_the_learn_between_training_rounds(tiny):
    """In a sweep's chunk program the learn (a loop of updates, each a matrix product) stays a
    `cond` on the schedule, which the members share: vmap would turn a cond on a per-member
    predicate into both branches and a select, the updates computed at every iteration."""
    cfg = config.replace(tiny.cfg, train={"train_every": 4})
    trainer, hparams = build(cfg)
    keys, hps = sweep.stack_inputs(cfg, hparams, sweep.members(cfg, range(2), {}))
    carry = jax.eval_shape(jax.vmap(trainer.init_kept), keys, hps)
    chunk = jax.make_jaxpr(jax.vmap(trainer.chunk_kept, in_axes=(0, 0, None)))(carry, hps, np.int32(0))

    def updates(eqn) -> bool:  # a loop whose body multiplies matrices
        return eqn.primitive.name in ("scan", "while") and any(e.primitive.name == "dot_general" for e in _inside(eqn))

    conds = [e for e in _eqns(chunk.jaxpr) if e.primitive.name == "cond"]
    assert any(updates(e) for c in conds for e in _inside(c))


def test_members_differ_by_seed_and_learning_rate(unsharded):
    first_layer = jax.tree.leaves(unsharded.params)[0]
    assert not np.allclose(first_layer[0], first_layer[1])  # seeds 0 and 1, same lr
    assert not np.allclose(first_layer[0], first_layer[NUM_SEEDS])  # seed 0 at both lrs


# ---- the CLI's sweep directory -----------------------------------------------------------------


def test_cli_writes_the_sweep_directory(cli_sweep, tiny_toml):
    assert {p.name for p in cli_sweep.dir.iterdir()} == OUT_FILES
    assert config.load(cli_sweep.dir / "config.toml") == config.load(tiny_toml)
    for figure in ("sweep.png", "sensitivity.png"):
        assert (cli_sweep.dir / figure).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    s = cli_sweep.summary
    assert (s["num_members"], s["num_devices"], s["num_processes"], s["num_padded"]) == (NUM_MEMBERS, 1, 1, 0)
    assert s["wall_s"] >= s["compile_s"] + s["run_s"] > 0
    assert "padded" not in cli_sweep.stderr


def test_cli_metrics_are_the_library_sweep(cli_sweep, unsharded):
    assert cli_sweep.metrics["members"] == [{"seed": s, "values": {"agent.lr": lr}} for lr in LRS
                                           for s in range(NUM_SEEDS)]
    assert_metrics_close(cli_sweep.metrics["metrics"], unsharded.metrics)


def test_cli_member_rows_are_the_last_chunk(cli_sweep):
    metrics = cli_sweep.metrics["metrics"]
    assert [(r["seed"], r["values"]) for r in cli_sweep.members] == [(m["seed"], m["values"])
                                                                     for m in cli_sweep.metrics["members"]]
    for i, row in enumerate(cli_sweep.members):
        for name in sweep.FINAL_METRICS:
            assert row[f"final_{name}"] == metrics[name][i][-1]
        assert row["env_steps_to_criterion"] is None  # stop_success = 0: no criterion


def test_cli_aggregate_is_over_the_seeds_of_each_grid_point(cli_sweep):
    points = cli_sweep.aggregate["points"]
    assert [p["values"] for p in points] == [{"agent.lr": lr} for lr in LRS]
    for p in points:
        rows = [r for r in cli_sweep.members if r["values"] == p["values"]]
        assert p["seeds"] == list(range(NUM_SEEDS))
        for name in sweep.FINAL_METRICS:
            finals = [r[f"final_{name}"] for r in rows]
            stats = p[f"final_{name}"]
            assert stats["mean"] == pytest.approx(np.mean(finals), abs=1e-12)
            assert stats["iqm"] == pytest.approx(np.mean(finals), abs=1e-12)  # 3 seeds: nothing trimmed
            assert stats["ci95"][0] <= stats["mean"] + 1e-12 and stats["mean"] <= stats["ci95"][1] + 1e-12
            assert min(finals) <= stats["ci95"][0] and stats["ci95"][1] <= max(finals)
    aggregate = json.loads((cli_sweep.dir / "aggregate.json").read_text())
    assert json.loads(cli_sweep.stdout)["points"] == aggregate["points"]
    table = cli_sweep.stderr.splitlines()  # the human-readable table; stdout holds one JSON document
    assert any(line.startswith("agent.lr=0.001 ") for line in table)
    assert any(line.startswith("agent.lr=0.003 ") for line in table)


def test_each_member_directory_is_a_run_directory(cli_sweep, tiny, unsharded):
    i = 4  # seed 1 at the second learning rate
    member_dir = cli_sweep.dir / "members" / str(i)
    assert {p.name for p in member_dir.iterdir()} == {"config.toml", "policy.npz", "metrics.jsonl"}
    cfg = run.load_run_config(member_dir)
    assert cfg == config.replace(tiny.cfg, train={"seed": 1}, agent={"lr": LRS[1]})
    trainer, _ = build(cfg)
    params = checkpoint.load(member_dir / "policy.npz", run.policy_template(trainer))
    for got, want in zip(jax.tree.leaves(params), jax.tree.leaves(unsharded.params), strict=True):
        np.testing.assert_array_equal(np.asarray(got), want[i])
    last = tiny.cfg.train.num_chunks - 1
    assert checkpoint.read_meta(member_dir / "policy.npz")["chunk"] == last  # keep_best off: the last chunk
    assert cli_sweep.members[i]["policy_chunk"] == last and cli_sweep.members[i]["policy_dir"] == "members/4"
    rows = [json.loads(line) for line in (member_dir / "metrics.jsonl").read_text(encoding="utf-8").splitlines()]
    assert [r["eval_mean_return"] for r in rows] == cli_sweep.metrics["metrics"]["eval_mean_return"][i]
    result = call("eval", str(member_dir), "--episodes", "2")
    assert result.rc == 0, result.stderr


def test_keep_best_in_one_program_keeps_the_chunk_a_single_run_keeps(tmp_path, jax_cache_dir):
    """`Trainer.train_kept` with keep_best and policy_history (what a sweep member keeps) against
    `run.train` with both (the chunked runner, which saves from the host): the same chunk, the same
    params, the same history. A tiny CartPole run of six chunks whose greedy return peaks at chunk 3
    (seed 0), so the kept policy is not the last one."""
    cfg = config.load(None, ["env.name=cartpole", "agent.hidden=[16]", "agent.lr=3e-3", "replay.capacity=2000",
                             "replay.batch_size=32", "train.num_envs=8", "train.total_env_steps=2400",
                             "train.chunk_env_steps=400", "train.learning_starts=400", "train.eval_envs=2",
                             "train.eval_episodes=1", "train.keep_best=true", "train.policy_history=true",
                             "train.seed=0"])
    trainer, hparams = build(cfg)
    _, params, chunk, metrics, history = jax.jit(trainer.train_kept)(jax.random.key(cfg.train.seed), hparams)
    rows = [{"chunk": c, **{k: float(v[c]) for k, v in jax.device_get(metrics).items()}}
            for c in range(cfg.train.num_chunks)]
    assert int(chunk) == run.best_chunk(rows)["chunk"] != cfg.train.num_chunks - 1

    def assert_close(got, want):
        for x, y in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), atol=ATOL, rtol=ATOL)

    with run.compilation_cache_at(jax_cache_dir):  # the member test's run compiled these programs
        summary = run.train(cfg, tmp_path / "run", progress=False)
    assert summary["policy_chunk"] == int(chunk)
    assert_close(params, checkpoint.load(tmp_path / "run" / "policy.npz", run.policy_template(trainer)))
    saved = run.load_history(tmp_path / "run")
    assert [c for c, _ in saved] == list(range(cfg.train.num_chunks))
    for c, agent_state in saved:
        assert_close(jax.tree.map(lambda x: x[c], history), agent_state.params)  # noqa: B023
    assert_close(saved[int(chunk)][1].params, params)

    # The sweep writes the same history into a member's directory.
    one = lambda tree: jax.tree.map(lambda x: np.asarray(x)[None], tree)  # noqa: E731
    result = sweep.SweepResult(params=one(params), policy_chunk=np.asarray([chunk]), history=one(history),
                               metrics=one(metrics), num_padded=0, num_devices=1, compile_s=0.0, run_s=0.0)
    sweep.write_member_dirs(tmp_path / "sweep", cfg, [sweep.Member(seed=0, values=())], result)
    from_sweep = run.load_history(tmp_path / "sweep" / "members" / "0")
    assert [c for c, _ in from_sweep] == list(range(cfg.train.num_chunks))
    for (_, a), (_, b) in zip(from_sweep, saved, strict=True):
        assert_close(a.params, b.params)


# ---- sharded over devices and hosts ------------------------------------------------------------


def test_sharded_sweep_equals_the_unsharded_one_and_compiles_each_program_once(background, unsharded):
    result = wait(background.sharded)
    assert result.rc == 0, result.stderr[-3000:]
    saved = np.load(background.root / "sharded.npz")
    assert (int(saved["num_devices"]), int(saved["num_padded"])) == (4, 2)
    # Each program once: the second chunk's carry is laid out as the first's.
    assert (int(saved["init_compiles"]), int(saved["chunk_compiles"])) == (1, 1)
    metrics = {k.removeprefix("metric_"): saved[k] for k in saved.files if k.startswith("metric_")}
    assert_metrics_close(metrics, unsharded.metrics)
    for i, want in enumerate(jax.tree.leaves(unsharded.params)):
        assert saved[f"param_{i}"].shape == want.shape
        np.testing.assert_allclose(saved[f"param_{i}"], want, atol=ATOL, rtol=ATOL)


def test_two_processes_give_the_results_of_one(background, cli_sweep):
    first, second = (wait(p) for p in background.hosts)
    assert first.rc == 0 and second.rc == 0, first.stderr[-3000:] + second.stderr[-3000:]
    out = background.root / "hosts_out_0"
    assert {p.name for p in out.iterdir()} == OUT_FILES
    assert not (background.root / "hosts_out_1").exists()  # only process 0 writes
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert (summary["num_processes"], summary["num_devices"], summary["num_padded"]) == (2, 4, 2)
    assert "padded with 2 copies of the last member" in first.stderr
    assert "grid point" in first.stderr and "grid point" not in second.stderr
    assert json.loads(first.stdout)["summary"]["num_processes"] == 2 and second.stdout == ""
    rows = json.loads((out / "members.json").read_text(encoding="utf-8"))
    assert len(rows) == len(cli_sweep.members)
    for got, want in zip(rows, cli_sweep.members, strict=True):
        assert (got["seed"], got["values"]) == (want["seed"], want["values"])
        for name in sweep.FINAL_METRICS:
            assert got[f"final_{name}"] == pytest.approx(want[f"final_{name}"], abs=ATOL)
    metrics = json.loads((out / "metrics.json").read_text(encoding="utf-8"))["metrics"]
    assert_metrics_close(metrics, cli_sweep.metrics["metrics"])


def test_a_process_whose_peer_never_joins_fails_within_the_timeout(background):
    """Process 0 of 2 alone: soon after --timeout seconds the JAX distributed service aborts it with a
    message, instead of waiting forever."""
    result = wait(background.lonely, timeout=120)
    assert result.rc != 0
    assert "distributed service detected fatal errors" in result.stderr
