"""Timing helper shared by the benchmark scripts (imported from their folder: `python benchmarks/<script>.py`)."""

from __future__ import annotations

import time

import jax


def compile_and_mean(f, *args, repeats: int) -> tuple[float, float]:
    """(seconds of the first call — compile and one run —, mean seconds of `repeats` further calls) of f(*args)."""
    t = time.perf_counter()
    jax.block_until_ready(f(*args))
    compile_s = time.perf_counter() - t
    t = time.perf_counter()
    for _ in range(repeats):
        out = f(*args)
    jax.block_until_ready(out)
    return compile_s, (time.perf_counter() - t) / repeats
