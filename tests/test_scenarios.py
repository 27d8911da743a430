"""`exolab scenarios` on a tiny stand-in dataset with the 8 × 14 × 5 structure: per-seed splits, outputs."""

import jax
import numpy as np

from exolab import scenarios
from learners.maml import MAMLConfig
from tasks import myo
from tasks.taskset import from_streams


def tiny_dataset():
    rng = np.random.default_rng(0)
    streams = [[(rng.normal(size=(60, 4)).astype(np.float32), rng.normal(size=(60, 3)).astype(np.float32))
                for _ in range(5)] for _ in range(112)]
    ts = from_streams(streams, window=12, horizon=4, target_stride=2)
    user, movement = np.repeat(np.arange(8), 14), np.tile(np.arange(14), 8)
    return myo.MyoDataset(ts, user, movement, movement >= 7, users=[])


def test_each_seed_gets_its_own_split_and_outputs_are_written(tmp_path):
    ds = tiny_dataset()
    mc = MAMLConfig(epochs=2, eval_every=1, n_way=4, windows_per_shot=2, eval_windows_per_shot=2)
    r = scenarios.run_scenario(ds, "new_users", "bilstm", mc, 2, jax.random.PRNGKey(0))
    assert len(r["maml"]) == 2 and np.all(np.isfinite(r["maml"])) and r["p"] is not None
    a, b = (myo.scenario_split(ds, "new_users", seed=s)["test_tasks"] for s in (0, 1))
    assert not np.array_equal(a, b), "seeds must differ in their split"
    scenarios.write_outputs(tmp_path, {"new_users": r}, 2)
    table = (tmp_path / "table.md").read_text()
    assert "| new_users |" in table and "paired t" in table and "failure" in table
    assert (tmp_path / "fig5.png").stat().st_size > 5000
