"""Does a compiled program fit its device? XLA's memory analysis of it against the memory still free there.

On a GPU a program that does not fit stops with XLA's RESOURCE_EXHAUSTED; on a CPU the host's kernel
kills the whole process when it runs out, so a batch job (a sweep) cannot report that configuration and
go on. `check_fits` raises MemoryError before the program runs instead.
"""

from __future__ import annotations

GIB = 2.0**-30


def free_bytes(device) -> int | None:
    """Bytes `device` can still allocate: its allocator's limit less what is in use (GPU), the host's
    MemAvailable (CPU, Linux); None where neither is known."""
    stats = device.memory_stats()
    if stats and "bytes_limit" in stats:
        return int(stats["bytes_limit"]) - int(stats.get("bytes_in_use", 0))
    if device.platform != "cpu":
        return None
    try:
        with open("/proc/meminfo") as f:
            return next(int(line.split()[1]) * 1024 for line in f if line.startswith("MemAvailable:"))
    except (OSError, StopIteration):
        return None


def check_fits(compiled, device, what: str) -> None:
    """MemoryError, saying what to change, if `compiled` (a `jax.stages.Compiled`) needs more memory for its
    temporaries and outputs than `device` has free. Its arguments are already allocated, so they do not count."""
    m = compiled.memory_analysis()
    free = free_bytes(device)
    if m is None or free is None:
        return
    need = m.temp_size_in_bytes + m.output_size_in_bytes - m.alias_size_in_bytes
    if need > free:
        raise MemoryError(
            f"{what} needs {need * GIB:.2f} GiB ({m.temp_size_in_bytes * GIB:.2f} GiB of temporaries) but "
            f"{free * GIB:.2f} GiB is free on {device.platform}:{device.id}; use fewer seeds, a smaller N-way, "
            f"K-shot or windows per shot, or a device with more memory")
