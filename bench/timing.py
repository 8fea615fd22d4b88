"""Timing a compiled program the way every bench script reports it: compile apart, best of repeats."""

from __future__ import annotations

import time
from collections.abc import Callable

import jax


def compile_and_best(run: Callable[[jax.Array], object], repeats: int = 3) -> tuple[float, float]:
    """(seconds of the first call, compile included; best of `repeats` later calls), each on a fresh key.

    run: a jitted function of a PRNG key; the clock stops when its outputs are ready.
    """
    start = time.perf_counter()
    jax.block_until_ready(run(jax.random.key(0)))
    first_s = time.perf_counter() - start
    times = []
    for i in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(run(jax.random.key(i + 1)))
        times.append(time.perf_counter() - start)
    return first_s, min(times)
