"""`exolab sweep` on a tiny task set: outputs, N/A for a configuration that cannot run, rerun skips."""

import json

import numpy as np

from exolab import cli, personalize, sweep
from learners import memory
from learners.maml import MAMLConfig
from tasks.taskset import from_streams


def tiny_data(cfg, key, progress=None, scenario="new_users", log=None):
    rng = np.random.default_rng(0)
    streams = [[(rng.normal(size=(80, 3)).astype(np.float32), rng.normal(size=(80, 3)).astype(np.float32))
                for _ in range(3)] for _ in range(8)]
    ts = from_streams(streams, window=16, horizon=4, target_stride=2)
    split = {"train_tasks": np.arange(6), "test_tasks": np.arange(6, 8), "train_shots": np.arange(3),
             "test_shots": np.arange(3)}
    return ts, split, {"source": "tiny", "scenario": scenario, "targets_in_rad": True, "sample_hz": 100.0,
                       "kinematic_channels": [0, 1, 2]}


def _learner_na(table) -> int:
    """N/A cells of the learners' rows (the baseline rows have their own)."""
    return sum(line.count("N/A") for line in table.read_text().splitlines() if line.startswith("| bilstm"))


def test_sweep_writes_table_marks_impossible_configs_and_skips_done(tmp_path, monkeypatch):
    """One program per configuration, then --group all: a decoder's configurations as one padded program give
    the same final losses, and a configuration the split cannot hold is still N/A on its own."""
    monkeypatch.setattr(personalize, "build_data", tiny_data)
    mc = MAMLConfig(epochs=2, eval_every=1, windows_per_shot=2, eval_windows_per_shot=2)
    kw = dict(decoders=["bilstm"], ways=[2], shots=[1, 2, 3], seeds=2, maml_cfg=mc,
              data_cfg=personalize.default_config(), log=lambda *a: None)
    recs = sweep.sweep(tmp_path, **kw)
    ok, ok2, na = recs
    assert ok["status"] == "ok" and len(ok["final_mse"]) == 2 and np.all(np.isfinite(ok["final_mse"]))
    assert na["status"] == "N/A" and "no query shot" in na["reason"]  # 3 shots per task, K=3 leaves none
    table = (tmp_path / "table.md").read_text()
    assert "| bilstm | 2 |" in table and "N/A" in table
    assert "| baseline: constant acceleration | – |" in table  # the encoder extrapolations on the same windows
    base = json.loads((tmp_path / "baselines.json").read_text())
    assert set(base) == {"1", "2"} and len(base["1"]["constant velocity"]) == 2
    assert len(base["2"]["ridge, calibrated on the shot, encoder channels only"]) == 2  # the field's regressor too
    assert "| baseline: ridge on window features (pooled) | – |" in table
    csv = (tmp_path / "results.csv").read_text().splitlines()
    assert len(csv) == 4 and csv[1].startswith("bilstm,2,1,2,2,ok")
    assert (tmp_path / "heatmap.png").stat().st_size > 5000 and (tmp_path / "curves" / "bilstm_2way_1shot.png").exists()
    stats = (tmp_path / "statistics.md").read_text()  # the study's tests: shots is the only factor that varies
    assert "**shots**" in stats and "**ways**" not in stats and "Bonferroni" in stats and "| bilstm | 2 | 2 |" in stats
    stamp = (tmp_path / "configs" / "bilstm_2way_1shot.json").stat().st_mtime_ns
    logs = []
    sweep.sweep(tmp_path, **(kw | {"log": logs.append}))
    assert "3 already done" in logs[0]
    assert (tmp_path / "configs" / "bilstm_2way_1shot.json").stat().st_mtime_ns == stamp
    assert json.loads((tmp_path / "configs" / "bilstm_2way_3shot.json").read_text())["status"] == "N/A"

    grouped = sweep.sweep(tmp_path / "grouped", **kw, group="all")
    assert [r["status"] for r in grouped] == ["ok", "ok", "N/A"]
    for a, g in zip(recs, grouped, strict=True):
        assert (a["ways"], a["shots"]) == (g["ways"], g["shots"])
        if a["status"] == "ok":
            np.testing.assert_allclose(g["final_mse"], a["final_mse"], rtol=1e-4)
            assert len(g["trained_with"]) == 2 and len(g["history"]) == len(a["history"])
    assert _learner_na(tmp_path / "grouped" / "table.md") == 1
    row = (tmp_path / "grouped" / "results.csv").read_text().splitlines()[1].split(",")
    assert row[10] == "bilstm_2way_1shot;bilstm_2way_2shot" and csv[1].split(",")[10] == ""  # shared wall_s


def test_a_configuration_too_large_for_free_memory_is_na_and_the_sweep_goes_on(tmp_path, monkeypatch):
    """On a CPU the kernel would kill the whole sweep mid-run; the compiled step's memory analysis stops it first."""
    monkeypatch.setattr(personalize, "build_data", tiny_data)
    monkeypatch.setattr(memory, "free_bytes", lambda device: 1)
    mc = MAMLConfig(epochs=2, eval_every=1, windows_per_shot=2, eval_windows_per_shot=2)
    kw = dict(decoders=["bilstm"], ways=[2], shots=[1, 2], seeds=2, maml_cfg=mc,
              data_cfg=personalize.default_config(), log=lambda *a: None)
    for group in ("none", "all"):  # a group that does not fit falls back to its configurations, which do not either
        recs = sweep.sweep(tmp_path / group, **kw, group=group)
        assert [r["status"] for r in recs] == ["N/A", "N/A"]
        assert all("MemoryError" in r["reason"] and "GiB is free on cpu" in r["reason"] for r in recs), recs
        assert _learner_na(tmp_path / group / "table.md") == 2


def test_sweep_cli_rejects_bad_arguments(capsys):
    assert cli.main(["sweep", "--models", "attention,resnet"]) == 2
    assert "unknown model" in capsys.readouterr().err
    assert cli.main(["sweep", "--scenario", "mars"]) == 2
    assert "unknown --scenario" in capsys.readouterr().err
    assert cli.main(["sweep", "--shots", "0"]) == 2


def test_sweep_decimates_the_recurrent_decoders_when_asked(tmp_path, monkeypatch):
    """--decimate reaches the recurrent decoders (window 16 → 4 LSTM steps) and is stored with each record;
    the attention decoder has no such hyper-parameter and runs as it is."""
    monkeypatch.setattr(personalize, "build_data", tiny_data)
    built = []
    real = sweep.make_decoder
    monkeypatch.setattr(sweep, "make_decoder", lambda *a, **kw: built.append(real(*a, **kw)) or built[-1])
    mc = MAMLConfig(epochs=2, eval_every=2, windows_per_shot=2, eval_windows_per_shot=2)
    recs = sweep.sweep(tmp_path, ["bilstm", "attention_cnn_lstm"], [2], [1], 1, mc, personalize.default_config(),
                       log=lambda *a: None, decimate=4)
    assert [r["status"] for r in recs] == ["ok", "ok"]
    assert recs[0]["decimate"] == 4 and "decimate" not in recs[1]
    assert built[0].module.decimate == 4 and "decimate" not in built[1].hparams
