"""NinaPro's subject split for `exolab personalize --data ninapro`: any folder of DB1 files, the test subjects
by flag (default: the highest-numbered third), named correctly, never meta-trained on."""

import numpy as np
import pytest
import scipy.io

from exolab import cli, personalize
from tasks import ninapro


def _write_subject(path, seed):
    """A small DB1-shaped exercise-1 file: an opening rest, 12 movements × 10 repetitions of 40 samples, rest
    between; the glove's offset differs by subject."""
    rng = np.random.default_rng(seed)
    stim, rep = [0] * 50, [0] * 50
    for mv in range(1, 13):
        for r in range(1, 11):
            stim += [mv] * 40 + [0] * 10
            rep += [r] * 40 + [0] * 10
    n = len(stim)
    scipy.io.savemat(path, {"emg": rng.random((n, 10)), "glove": rng.normal(size=(n, 22)) + 10 * seed,
                            "restimulus": np.array(stim)[:, None], "rerepetition": np.array(rep)[:, None]})


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    d = tmp_path_factory.mktemp("db1")
    for s in (2, 3, 5, 8, 9, 11):
        _write_subject(d / f"S{s}_A1_E1.mat", s)
    return d


def test_default_test_subjects_are_the_highest_third_and_labels_name_them():
    assert ninapro.default_test_subjects([1, 2, 3, 4, 7, 8, 9, 10, 11, 12, 13, 14, 15]) == [12, 13, 14, 15]
    assert ninapro.default_test_subjects([5, 1]) == [5]
    with pytest.raises(ValueError, match="at least 2 subjects"):
        ninapro.default_test_subjects([3])
    assert ninapro.subject_label([1, 2, 3, 4, 7, 8, 9, 10]) == "S1–S4, S7–S10"
    assert ninapro.subject_label([11, 3, 4]) == "S3, S4, S11"


def test_any_folder_splits_by_subject_and_the_summary_names_the_test_subjects(folder):
    for test_subjects, expect in ((None, [9, 11]), ((3, 8), [3, 8])):
        cfg = personalize.PersonalizeConfig(data="ninapro", data_dir=str(folder), test_subjects=test_subjects)
        ts, split, meta = personalize.build_data(cfg, key=None)
        names = np.asarray(ts.task_names)
        subj = lambda ids, names=names: {int(n.split("/")[0][1:]) for n in names[ids]}  # noqa: E731
        mov = lambda ids, names=names: {int(n.split("/")[1][1:]) for n in names[ids]}  # noqa: E731
        assert sorted(subj(split["test_tasks"])) == expect == meta["test_subjects"]
        assert subj(split["train_tasks"]) == {2, 3, 5, 8, 9, 11} - set(expect)
        assert mov(split["train_tasks"]) == set(range(1, 10)) and mov(split["test_tasks"]) == {10, 11, 12}
        assert len(split["test_tasks"]) == 3 * len(expect)
        assert ninapro.subject_label(expect) in meta["scenario"].split("→")[1]


def test_calibration_subtracts_each_subjects_opening_rest_posture_and_nothing_else(folder, tmp_path):
    raw, cal = (ninapro.load_tasks(folder, subjects=[2, 11], calibrate=c) for c in (False, True))
    lengths = np.asarray(raw.lengths)
    for i, s in enumerate((2, 11)):
        rest = ninapro.load_subject(folder / f"S{s}_A1_E1.mat")["glove"][:50].mean(0)
        for t in range(12 * i, 12 * i + 12):
            for k in range(raw.n_shots):
                n = lengths[t, k]
                d = np.asarray(raw.targets[t, k, :n]) - np.asarray(cal.targets[t, k, :n])
                np.testing.assert_allclose(d, np.broadcast_to(rest, d.shape), atol=1e-4)
    np.testing.assert_array_equal(raw.signals, cal.signals)  # the EMG is untouched
    _write_subject(tmp_path / "S1_A1_E1.mat", 1)
    rec = ninapro.load_subject(tmp_path / "S1_A1_E1.mat")
    rec["restimulus"][:45] = 1  # moving from the first sample: nothing to calibrate on
    with pytest.raises(ValueError, match="calibrate=False"):
        ninapro.rest_posture(rec)


def test_bad_test_subjects_and_empty_folders_are_clear_errors(folder, tmp_path, capsys):
    for bad, match in (((4,), r"\[4\] are not there"), ((2, 3, 5, 8, 9, 11), "some, not all")):
        cfg = personalize.PersonalizeConfig(data="ninapro", data_dir=str(folder), test_subjects=bad)
        with pytest.raises(ValueError, match=match):
            personalize.build_data(cfg, key=None)
    assert cli.main(["personalize", "--data", "ninapro", "--data-dir", str(tmp_path), "--out",
                     str(tmp_path / "o")]) == 2
    assert "no NinaPro DB1 files" in capsys.readouterr().err
    assert cli.main(["personalize", "--test-subjects", "1,2", "--out", str(tmp_path / "o")]) == 2
    assert "apply to --data ninapro" in capsys.readouterr().err
    assert cli.main(["personalize", "--data", "ninapro", "--emg", "musculo", "--out", str(tmp_path / "o")]) == 2
    assert "does not apply to --data ninapro" in capsys.readouterr().err
