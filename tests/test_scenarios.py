"""`exolab scenarios` on a tiny stand-in dataset with the 8 × 14 × 5 structure: per-seed splits, outputs, resume."""

import numpy as np
import pytest

from exolab import scenarios
from learners.maml import MAMLConfig
from tasks import myo
from tasks.taskset import from_streams


def tiny_dataset():
    """21 channels whose last three (the 'encoders') are the targets, like the simulated dataset's."""
    rng = np.random.default_rng(0)
    streams = []
    for _ in range(112):
        task = []
        for _ in range(5):
            x = rng.normal(size=(60, 21)).astype(np.float32)
            x[:, 18:] = np.cumsum(x[:, 18:], 0) * 0.1
            task.append((x, x[:, 18:].copy()))
        streams.append(task)
    ts = from_streams(streams, window=12, horizon=4, target_stride=2)
    user, movement = np.repeat(np.arange(8), 14), np.tile(np.arange(14), 8)
    return myo.MyoDataset(ts, user, movement, movement >= 7, users=[])


class _Kill(Exception):
    pass


def _bar(seen, kill_at=None):
    class Bar:
        def __init__(self, name, total, unit):
            assert total == 12, "the three learners' epochs"

        def update(self, epoch, note=""):
            if epoch == kill_at:
                raise _Kill
            seen.append(epoch)

        def close(self):
            pass

    return Bar


def test_killed_run_resumes_to_the_uninterrupted_result_and_finished_scenarios_are_kept(tmp_path, monkeypatch):
    ds = tiny_dataset()
    mc = MAMLConfig(epochs=4, eval_every=2, n_way=4, windows_per_shot=2, eval_windows_per_shot=2)
    kw = dict(decoder="bilstm", mc=mc, seeds=2, small=True, scenarios=["new_users"], dataset=ds, log=lambda s: None)
    full = scenarios.compare(tmp_path / "full", **kw)
    r = full["new_users"]
    assert len(r["maml"]) == 2 and np.all(np.isfinite(r["maml"])) and r["p"] is not None
    a, b = (myo.scenario_split(ds, "new_users", seed=s)["test_tasks"] for s in (0, 1))
    assert not np.array_equal(a, b), "seeds must differ in their split"
    table = (tmp_path / "full" / "table.md").read_text()
    assert "| new_users |" in table and "paired t" in table and "failure" in table
    assert (tmp_path / "full" / "fig5.png").stat().st_size > 5000
    seen = []
    with pytest.raises(_Kill):  # killed in MAML's epoch 3, after its epoch-2 checkpoint
        scenarios.compare(tmp_path / "killed", **kw, progress=_bar(seen, kill_at=3))
    assert seen == [1, 2] and not (tmp_path / "killed" / "scenarios").exists()
    seen.clear()
    resumed = scenarios.compare(tmp_path / "killed", **kw, progress=_bar(seen))
    assert seen == list(range(3, 13)), "MAML resumes after its checkpoint, then the other learners train"
    for k in ("maml", "standalone", "pooled_finetuned", "maml_kinematics"):
        np.testing.assert_allclose(resumed["new_users"][k], full["new_users"][k], rtol=1e-5)

    def no_training(*a, **k):
        raise AssertionError("a finished scenario must not be trained again")

    monkeypatch.setattr(scenarios, "run_scenario", no_training)
    again = scenarios.compare(tmp_path / "killed", **(kw | {"dataset": None}))
    assert again["new_users"]["maml"] == resumed["new_users"]["maml"]
    with pytest.raises(ValueError, match="different run .seeds: 2 there, 3 here"):
        scenarios.compare(tmp_path / "killed", **(kw | {"seeds": 3}))
    with pytest.raises(ValueError, match="different run .outer_decay: None there, cosine here"):
        scenarios.compare(tmp_path / "killed", **kw, outer_decay="cosine")
    with pytest.raises(ValueError, match="outer learning-rate decay must be one of constant, cosine"):
        scenarios.compare(tmp_path / "killed", **kw, outer_decay="step")


@pytest.mark.parametrize("movement_split", ["load", "random"])
def test_all_four_scenarios_run_end_to_end(tmp_path, movement_split):
    mc = MAMLConfig(epochs=2, eval_every=1, n_way=4, k_shot=1, windows_per_shot=2, eval_windows_per_shot=2)
    r = scenarios.compare(tmp_path, "attention_cnn_lstm", mc, 2, True, dataset=tiny_dataset(), log=lambda *a: None,
                      movement_split=movement_split)
    assert list(r) == list(myo.SCENARIOS)
    for res in r.values():
        assert len(res["maml"]) == 2 and np.all(np.isfinite(res["maml"] + res["standalone"]))
    assert (tmp_path / "fig5.png").exists() and "new_repetitions" in (tmp_path / "table.md").read_text()
    for res in r.values():  # the twin and the extrapolations beside the learners, on every scenario
        assert len(res["maml_kinematics"]) == 2 and set(res["baselines"]) == {
            "hold last encoder reading", "constant velocity", "constant acceleration"}
    assert "MAML, kinematics only (deg)" in (tmp_path / "table.md").read_text()
    for res in r.values():  # what adaptation does, for every learner, paired over the scenario's test tasks
        a = res["adaptation"]
        assert set(a) == {"maml", "standalone", "maml_kinematics"} and all(0 <= e["p_value"] <= 1 for e in a.values())
        assert np.isclose(a["standalone"]["mean_b"], np.mean(res["standalone"]))
    assert "What adaptation does" in (tmp_path / "table.md").read_text()
    assert all(len(res["stability"]["maml"]["per_seed"]) == 2 for res in r.values())
    assert "Training stable" in (tmp_path / "table.md").read_text()


def test_new_repetitions_tests_on_time_halves_of_the_held_out_repetition():
    ds = tiny_dataset()
    split = myo.scenario_split(ds, "new_repetitions", seed=3)
    ts = myo.scenario_tasks(ds, "new_repetitions")
    held = sorted(set(range(5)) - set(split["train_shots"].tolist()))
    assert len(held) == 1 and list(split["test_shots"]) == [5 + 2 * held[0], 6 + 2 * held[0]]
    sig, L = np.asarray(ds.tasks.signals), int(ds.tasks.lengths[7, held[0]])
    first, second = (np.asarray(ts.signals)[7, s] for s in split["test_shots"])
    np.testing.assert_array_equal(first[: L // 2], sig[7, held[0], : L // 2])
    np.testing.assert_array_equal(second[: L - L // 2], sig[7, held[0], L // 2 : L])
    np.testing.assert_array_equal(np.asarray(ts.lengths)[7, split["test_shots"]], [L // 2, L - L // 2])


def test_the_maml_flags_reach_the_learner_and_a_non_default_variant_runs(tmp_path, monkeypatch):
    """`exolab scenarios` takes `exolab personalize`'s MAML flags (inner optimiser, outer lr, clipping, MAML++'s
    multi-step loss, ...): they reach the MAMLConfig that MAML trains with, and the run's description."""
    import json

    from exolab.cli import main

    seen = []
    make_maml = scenarios.make_maml
    monkeypatch.setattr(scenarios, "make_maml", lambda mc, *a, **k: seen.append(mc) or make_maml(mc, *a, **k))
    monkeypatch.setattr(scenarios.myo_cache, "dataset", lambda *a, **k: tiny_dataset())
    out = tmp_path / "o"
    argv = ["scenarios", "--scenarios", "new_users", "--decoder", "bilstm", "--seeds", "2", "--epochs", "2",
            "--eval-every", "1", "--windows", "2", "--n-way", "4", "--eval-windows-per-shot", "2", "--small",
            "--inner-optimizer", "adam", "--inner-steps", "3", "--inner-lr", "1e-3", "--outer-lr", "1e-3",
            "--outer-clip", "1.0", "--multi-step-loss", "--no-kinematics-only", "--outer-decay", "cosine",
            "--out", str(out)]
    assert main(argv) == 0
    want = dict(inner_optimizer="adam", inner_steps=3, inner_lr=1e-3, outer_lr=1e-3, outer_clip=1.0,
                multi_step_loss=True, epochs=2, eval_every=1, windows_per_shot=2, n_way=4, eval_windows_per_shot=2)
    assert len(seen) == 1, "no kinematics-only twin with --no-kinematics-only"
    assert {k: getattr(seen[0], k) for k in want} == want
    saved = json.loads((out / "scenarios" / "new_users.json").read_text())
    assert {k: saved["description"]["maml"][k] for k in want} == want
    assert saved["description"]["kinematics_only"] is False and saved["description"]["outer_decay"] == "cosine"
    r = saved["results"]
    assert "maml_kinematics" not in r and set(r["adaptation"]) == {"maml", "standalone"}
    assert np.all(np.isfinite(r["maml"] + r["standalone"])) and len(r["stability"]["maml"]["per_seed"]) == 2
    assert main(["scenarios", "--inner-optimizer", "rmsprop", "--out", str(tmp_path / "bad")]) == 2
