"""`exolab bridge --sim --experiment tracking`: the bridge's control loop drives the MJX exo3 through simulated
boards on pty pairs; and what the bridge command says about bad device arguments."""

import json

import numpy as np
import pytest

from bridge import log
from exolab.cli import main


@pytest.mark.slow  # ~45 s; tests/test_bridge_personalize.py runs the same links, loop and plant in the default suite
def test_bridge_sim_runs_hardware_in_the_loop(tmp_path, capsys):
    out = tmp_path / "hil"
    assert main(["bridge", "--sim", "--experiment", "tracking", "--seconds", "1.5", "--delay-margin-ms", "",
                 "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    # real time on a loaded 2-core CI machine is approximate: the loop keeps most of its 250 Hz ticks and the
    # plant most of its 2 ms steps (the summary reports both exactly)
    assert s["ticks"] > 0.5 * 1.5 * 250
    assert s["plant_steps"] >= 0.95 * 1.5 / 0.002 and s["plant_steps_skipped"] < 0.25 * s["plant_steps"]
    assert s["encoder_frames_lost"] == 0 and s["acks"] >= s["ticks"] - 2
    records = [r for r in log.read(out / "loop.jsonl") if "cmd" in r]
    assert len(records) == s["ticks"]
    q = np.array([r["q"] for r in records[5:]])
    assert q[:, 2].max() > 40.0  # the elbow followed the reach (10° → 70°) through the bridge
    assert all(np.all(np.abs(r["cmd"]) <= 40.0) for r in records)
    assert np.isfinite(s["hil_rmse_deg"]).all() and (out / "tracking.png").exists()
    assert "pure simulation" in capsys.readouterr().out


@pytest.mark.parametrize("argv, says", [
    ([], "--sim (simulated rig), or --port/--encoders/--emg"),
    (["--port", "/dev/ttyACM0"], "missing: --emg, --encoders"),
    (["--sim", "--emg", "h:1"], "leave out --port/--encoders/--emg"),
    (["--port", "a", "--encoders", "b", "--emg", "nohost"], "is not HOST:PORT"),
    (["--port", "a", "--encoders", "b", "--emg", "h:1", "--experiment", "tracking"], "--sim only"),
    (["--sim", "--adapt-steps", "0"], "adapt_steps must be ≥ 1"),
    (["--port", "a", "--encoders", "b", "--emg", "h:1", "--aux-gyro", "x"], "--aux-gyro"),
    (["--port", "/nonexistent/tty", "--encoders", "b", "--emg", "h:1"], "cannot open /nonexistent/tty"),
])
def test_bridge_says_what_is_wrong_with_its_devices(argv, says, capsys):
    assert main(["bridge", *argv]) == 2
    assert says in capsys.readouterr().err
