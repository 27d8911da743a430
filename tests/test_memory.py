"""`learners.memory`: a compiled program's needs against the memory its device has free."""

import pathlib

import jax
import jax.numpy as jnp
import pytest

from learners import memory


def test_free_bytes_of_this_cpu_is_the_hosts_available_memory():
    if not pathlib.Path("/proc/meminfo").exists():
        pytest.skip("no /proc/meminfo (not Linux): free memory is unknown and nothing is checked")
    free = memory.free_bytes(jax.devices("cpu")[0])
    total = int(pathlib.Path("/proc/meminfo").read_text().split("MemTotal:")[1].split()[0]) * 1024
    assert 0 < free <= total


def test_check_fits_raises_only_when_the_program_needs_more_than_is_free(monkeypatch):
    x = jnp.ones((256, 256))
    compiled = jax.jit(lambda x: jnp.sort(x @ x, axis=0) @ x).lower(x).compile()
    m = compiled.memory_analysis()
    need = m.temp_size_in_bytes + m.output_size_in_bytes - m.alias_size_in_bytes
    assert need >= 256 * 256 * 4
    device = jax.devices()[0]
    monkeypatch.setattr(memory, "free_bytes", lambda d: need)
    memory.check_fits(compiled, device, "the test program")
    monkeypatch.setattr(memory, "free_bytes", lambda d: need - 1)
    with pytest.raises(MemoryError, match=r"the test program needs \d+\.\d\d GiB .* fewer seeds"):
        memory.check_fits(compiled, device, "the test program")
    monkeypatch.setattr(memory, "free_bytes", lambda d: None)  # unknown: nothing to check against
    memory.check_fits(compiled, device, "the test program")
