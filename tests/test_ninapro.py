"""NinaPro DB1 loader on the real files in ../shared/data (skipped where absent)."""

import jax
import numpy as np
import pytest

from tasks import ninapro
from tasks.taskset import sample_episode

pytestmark = pytest.mark.skipif(
    not ninapro.DEFAULT_DIR.is_dir(), reason=f"NinaPro DB1 files not found at {ninapro.DEFAULT_DIR}"
)


def test_real_subject_file_has_the_documented_layout():
    files = ninapro.subject_files()
    assert set(files) == {1, 2, 3, 4, 7, 8, 9, 10, 11, 12, 13, 14, 15}
    rec = ninapro.load_subject(files[1])
    assert rec["emg"].shape[1] == 10 and rec["glove"].shape[1] == 22
    assert set(np.unique(rec["restimulus"])) == set(range(13))
    segs = ninapro.segments(rec, 1)
    assert len(segs) == 10 and all(200 < len(x) < 600 for x, _ in segs)  # ~3 s at 100 Hz


def test_tasks_from_two_subjects_sample_like_any_taskset():
    ts = ninapro.load_tasks(subjects=[1, 2], glove_channels=[0, 3, 6])
    assert ts.n_tasks == 24 and ts.n_shots == 10 and ts.task_names[0] == "S1/M1"
    assert ts.signals.shape[-1] == 10 and ts.targets.shape[-1] == 3
    ep = sample_episode(jax.random.PRNGKey(0), ts, np.arange(24), n_way=5, k_shot=4, windows_per_shot=3)
    assert ep.support_x.shape == (5, 12, 25, 10) and ep.query_y.shape == (5, 18, 10, 3)
    assert np.all(np.isfinite(np.asarray(ep.query_x)))


def test_missing_folder_says_where_to_put_the_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="put the exercise-1"):
        ninapro.subject_files(tmp_path)
