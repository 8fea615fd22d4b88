"""Fixtures that several test modules share (a module asks for them by name or with
`pytestmark = pytest.mark.usefixtures(...)`)."""

from __future__ import annotations

import jax
import pytest
from jax.experimental.compilation_cache import compilation_cache

from jaxrl_robots.cli import CACHE_ENV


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
