"""`exolab personalize` end to end on a tiny configuration: outputs, units, export, and resume."""

import json

import numpy as np
import pytest
from notebook_run import ROOT, errors

from exolab import cli, personalize
from learners import export
from learners.maml import MAMLConfig
from tasks import ninapro

TINY = personalize.PersonalizeConfig(
    small_data=True, seeds=2, scratch_steps=3,
    maml=MAMLConfig(epochs=4, eval_every=2, n_way=4, windows_per_shot=2, eval_windows_per_shot=4))


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("personalize")
    personalize.run(TINY, out, log=lambda *a: None)
    return out


def test_writes_results_plots_checkpoints_and_export(run_dir):
    r = json.loads((run_dir / "results.json").read_text())
    assert set(r["final"]) == {"maml", "pooled (standalone)", "pooled+fine-tune", "scratch", "maml, kinematics only",
                               "hold last encoder reading", "constant velocity", "constant acceleration",
                               "ridge on window features (pooled)", "ridge, calibrated on the shot",
                               "ridge on window features (pooled), encoder channels only",
                               "ridge, calibrated on the shot, encoder channels only",
                               "ridge on window features (pooled), IMU and encoder channels (no EMG)",
                               "ridge, calibrated on the shot, IMU and encoder channels (no EMG)"}
    for v in r["final"].values():
        assert len(v["mse"]) == 2 and np.all(np.isfinite(v["mse"])) and np.all(np.asarray(v["rmse_deg"]) > 0)
        assert np.shape(v["per_task"]) == (2, 14)
    # the extrapolations see what the decoders see: 80 ms ahead a tuned line beats holding the last reading
    assert np.mean(r["final"]["constant velocity"]["rmse_deg"]) < np.mean(r["final"]["hold last encoder reading"][
        "rmse_deg"])
    assert r["ridge_emg"]["pooled"]["n_tasks"] == 14 and "What the EMG adds" in (run_dir / "summary.md").read_text()
    assert "joint torques" in r["meta"]["source"]  # the small dataset's quick population (the default is musculo)
    h = r["headline"]
    assert h["n_tasks"] == 14 and 0 <= h["p_value"] <= 1 and h["better"] in ("maml", "maml, kinematics only")
    assert [h["epoch"] for h in r["histories"]["maml"]] == [2, 4]
    a = r["adaptation"]  # every adapted learner: loss before against after, paired over the test tasks
    assert set(a) == {"maml", "pooled+fine-tune", "maml, kinematics only"}
    assert all(e["n_tasks"] == 14 and 0 <= e["p_value"] <= 1 and 0 <= e["tasks_a_better"] <= 14 for e in a.values())
    np.testing.assert_allclose(a["maml"]["mean_b"], np.mean(r["maml_before_adaptation"]["per_task"]), rtol=1e-6)
    np.testing.assert_allclose(a["pooled+fine-tune"]["mean_b"], np.mean(r["final"]["pooled (standalone)"]["per_task"]),
                               rtol=1e-6)
    assert r["timing"]["adaptation_ms"] > 0 and r["timing"]["inference_ms"] > 0
    summary = (run_dir / "summary.md").read_text()
    assert "query MSE (z-scored targets²)" in summary and "RMSE (deg)" in summary and "Wilcoxon" in summary
    assert "80.5 ms ahead" in summary and "What adaptation does" in summary and "Training stable" in summary
    assert set(r["stability"]) == {"maml", "pooled", "maml_kinematics"} and len(r["stability"]["maml"]["ratio"]) == 2
    for f in ("curves.png", "prediction.png"):
        assert (run_dir / f).stat().st_size > 10_000
    assert sorted(p.name for p in (run_dir / "checkpoints" / "maml").iterdir() if p.name.isdigit()) == ["2", "4"]


def test_exported_decoder_runs_on_numpy_and_rejects_bad_input(run_dir):
    f = export.load(run_dir / "decoder")
    m = f.manifest
    assert m["input"]["shape"] == ["batch", 481, 21] and m["window_samples"] == 481
    x = np.random.default_rng(0).normal(size=(3, 481, 21)).astype(np.float32)
    y = f(x)
    assert y.shape == (3, 5, 3) and np.all(np.isfinite(y))
    np.testing.assert_allclose(f(x[0]), y[0], rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="shape"):
        f(x[:, :100])
    with pytest.raises(TypeError, match="dtype"):
        f(x.astype(np.float64))
    with pytest.raises(FileNotFoundError, match="not an exported function"):
        export.load(run_dir)


def test_rerun_resumes_from_checkpoints_without_retraining(run_dir):
    before = json.loads((run_dir / "results.json").read_text())
    personalize.run(TINY, run_dir, log=lambda *a: None)
    after = json.loads((run_dir / "results.json").read_text())
    assert after["histories"] == before["histories"] and after["final"] == before["final"]


def test_paired_comparison_of_identical_losses_is_no_difference_not_an_error():
    r = {"per_task": [[0.5, 0.7, 0.2]]}
    e = personalize.paired(r, r, "after", "before")
    assert e["p_value"] == e["t_p_value"] == 1.0 and e["better"] == "neither" and e["tasks_a_better"] == 0
    lower = {"per_task": [[0.4, 0.6, 0.1]]}
    assert personalize.paired(lower, r, "after", "before")["better"] == "after"


def test_cli_maml_flags_reach_the_config_and_bad_ones_are_refused(monkeypatch, tmp_path, capsys):
    seen = []
    monkeypatch.setattr(personalize, "run", lambda cfg, out, progress=None: seen.append(cfg))
    assert cli.main(["personalize", "--out", str(tmp_path), "--inner-optimizer", "adam", "--inner-steps", "10",
                     "--inner-lr", "1e-3", "--inner-lr-mode", "per_layer_step", "--multi-step-loss", "--outer-clip",
                     "1", "--adapt-only", "head", "--epochs", "7"]) == 0
    m = seen[0].maml
    assert (m.inner_optimizer, m.inner_steps, m.inner_lr, m.inner_lr_mode, m.multi_step_loss, m.outer_clip,
            m.adapt_only, m.epochs) == ("adam", 10, 1e-3, "per_layer_step", True, 1.0, "head", 7)
    assert m.outer_lr == MAMLConfig().outer_lr and m.first_order_until == 0  # untouched fields keep their defaults
    assert cli.main(["personalize", "--out", str(tmp_path), "--outer-clip", "-1"]) == 2
    assert "outer_clip" in capsys.readouterr().err


def test_cli_rejects_unknown_decoder_and_bad_seeds(capsys):
    assert cli.main(["personalize", "--decoder", "transformer"]) == 2
    assert "unknown --decoder" in capsys.readouterr().err
    assert cli.main(["personalize", "--seeds", "0", "--out", "/tmp/exolab-unused"]) == 2
    assert "--seeds" in capsys.readouterr().err


@pytest.mark.slow  # ~260 s on 2 cores (every program recompiles at NinaPro's shapes); tests/test_ninapro.py checks
# the loader on the real files and the fixture above runs the same protocol in the default suite
@pytest.mark.skipif(not ninapro.DEFAULT_DIR.is_dir(), reason=f"NinaPro DB1 files not found in {ninapro.DEFAULT_DIR}")
def test_ninapro_protocol_runs_on_the_real_files(tmp_path):
    cfg = personalize.PersonalizeConfig(
        data="ninapro", seeds=1, scratch_steps=3,
        maml=MAMLConfig(epochs=2, eval_every=1, n_way=4, windows_per_shot=2, eval_windows_per_shot=4))
    r = personalize.run(cfg, tmp_path, log=lambda *a: None)
    assert r["meta"]["source"].startswith("NinaPro") and not r["meta"]["targets_in_rad"]
    assert all(np.isfinite(v["mse"][0]) and "rmse_deg" not in v for v in r["final"].values())
    assert export.load(tmp_path / "decoder").manifest["input"]["shape"] == ["batch", 25, 10]


def test_personalisation_notebook_executes(run_dir):
    """notebooks/01 last in this module (run_dir first): its dataset, meta-training epoch and evaluator have the
    shapes of the tiny run above, so the persistent compilation cache serves them (tests/test_notebooks.py)."""
    assert not errors(ROOT / "notebooks" / "01_personalisation.ipynb")
