"""Fixtures that several test modules share (a module asks for them by name or with
`pytestmark = pytest.mark.usefixtures(...)`)."""

from __future__ import annotations

import jax
import pytest
from jax.experimental.compilation_cache import compilation_cache


@pytest.fixture(scope="module")
def jax_cache_dir(tmp_path_factory):
    """A persistent compilation cache for the asking module only, so that its runs (and its
    subprocesses, given the path) load one another's executables; the previous setting is put
    back after. Reset first as well: an earlier module's compile may have settled the cache as
    unused."""
    path = tmp_path_factory.mktemp("jax_cache")
    previous = jax.config.jax_compilation_cache_dir
    compilation_cache.reset_cache()
    jax.config.update("jax_compilation_cache_dir", str(path))
    yield path
    jax.config.update("jax_compilation_cache_dir", previous)
    compilation_cache.reset_cache()
