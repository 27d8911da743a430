"""On 8 forced host devices, sharded PPO and MAML (tasks, seeds) equal their 1-device results."""

import os
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).parents[1]


def test_sharded_results_equal_one_device():
    flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=8".strip()
    env = {**os.environ, "XLA_FLAGS": flags, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-m", "tests.sharding_check"], cwd=ROOT, env=env, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    lines = dict(line.split() for line in r.stdout.splitlines() if line.count(" ") == 1)
    assert set(lines) == {"ppo_8_devices", "ppo_run_loop_8_devices", "maml_tasks_8_devices", "maml_seeds_8_devices",
                          "meta_train_seeds_8_devices"}
    for name, d in lines.items():
        assert float(d) < 1e-5, (name, d)


def test_bad_device_requests_are_clear():
    from learners.sharding import device_mesh, shard_batch

    with pytest.raises(ValueError, match="devices"):
        device_mesh(10_000)
    import jax.numpy as jnp

    mesh = device_mesh(1)
    assert shard_batch({"x": jnp.ones((3, 2))}, mesh)["x"].shape == (3, 2)
