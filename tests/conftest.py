"""Fixtures that several test modules share (a module asks for them by name or with
`pytestmark = pytest.mark.usefixtures(...)`)."""

from __future__ import annotations

import jax
import pytest
from jax.experimental.compilation_cache import compilation_cache

from jaxrl_robots.cli import CACHE_ENV

# Modules whose tests train a learner, compile many programs, compile an MJX contact model's step
# (the balancer, the spherical robot, the explorer: each such program takes many seconds on a CPU)
# or run the CLI in subprocesses: the slow tier. The rest (unit tests, and reference tests of the
# classic envs and the Panda's kinematics) is the fast tier, `python -m pytest -m "not slow"`, for
# the edit-test loop of work on the framework; an env's own module is run by name while it changes.
SLOW_MODULES = frozenset({
    "test_action_mask", "test_balancer", "test_bench_breakdown", "test_bench_env", "test_brax_compat",
    "test_brax_peers", "test_cli", "test_compile_cache", "test_ddpg", "test_explorer", "test_extending",
    "test_faults", "test_hindsight", "test_imitation", "test_learning", "test_loggers", "test_obs_features",
    "test_panda_learning", "test_render", "test_results", "test_run_programs", "test_scaling", "test_spherical",
    "test_spherical_tables", "test_sweep", "test_sweep_efficiency", "test_time_to_result", "test_train_window",
})


# Modules that take longest, in that order. pytest-xdist (`-n auto --dist loadfile` in pyproject.toml)
# hands each module whole to one worker in collection order, so these are collected first: started
# last, one of them would keep a worker busy after the other has run out of modules.
LONGEST_FIRST = (
    "test_spherical_tables", "test_results", "test_faults", "test_cli", "test_sweep", "test_ddpg",
    "test_compile_cache", "test_explorer", "test_brax_compat", "test_learning", "test_render", "test_spherical",
    "test_panda", "test_obs_features", "test_imitation", "test_panda_learning", "test_run_programs",
    "test_export", "test_classic",
)


def pytest_ignore_collect(collection_path, config):
    """Under exactly `-m "not slow"` (the fast tier) the slow modules are not imported at all: each
    worker would import them only to deselect every test, and their imports cost seconds."""
    if config.getoption("markexpr") == "not slow" and collection_path.stem in SLOW_MODULES:
        return True
    return None


def _module(item) -> str:
    return item.module.__name__.rsplit(".", 1)[-1]


def pytest_collection_modifyitems(config, items):
    del config
    for item in items:
        if _module(item) in SLOW_MODULES:
            item.add_marker(pytest.mark.slow)
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(_module(item), len(rank)))  # stable: a module keeps its order


@pytest.fixture(scope="session", autouse=True)
def cli_cache_dir(tmp_path_factory):
    """The CLI's compilation cache (on by default, as users get it) in a folder of this session,
    inherited by every subprocess: the suite never writes into the user's ~/.cache, and every
    session starts cold, as on a fresh CI machine, so no test passes only on a warm cache."""
    path = tmp_path_factory.mktemp("cli_cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(CACHE_ENV, str(path))
        yield path


@pytest.fixture(scope="module")
def jax_cache_dir(tmp_path_factory):
    """A persistent compilation cache for the asking module only, so that its runs (and its
    subprocesses, given the path) load one another's executables; the previous setting is put
    back after. Reset first as well: an earlier module's compile may have settled the cache as
    unused. The CLI's cache (in-process and in subprocesses that inherit the environment) is
    this folder too."""
    path = tmp_path_factory.mktemp("jax_cache")
    previous = jax.config.jax_compilation_cache_dir
    compilation_cache.reset_cache()
    jax.config.update("jax_compilation_cache_dir", str(path))
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(CACHE_ENV, str(path))
        yield path
    jax.config.update("jax_compilation_cache_dir", previous)
    compilation_cache.reset_cache()
