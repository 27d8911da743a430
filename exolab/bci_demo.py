"""The EEG-driven robot, end to end: a stream of trials is preprocessed and decoded one 6 s window at a time,
each decoded class becomes a command, the command travels as `cmd_vel` twists over the loopback
publish/subscribe bridge (`bridge.twist`), and a robot node — a thread subscribed to the stream — runs
`diffdrive` in MJX under the velocity controller, one control period per message.

`run(fitted, fold, trials, out)` returns per-trial true/decoded commands, the processing + inference time
of each window, the displacement each command produced, and writes demo_path.png (the driven path coloured
by decoded command, beside the path the true commands would have driven).
"""

from __future__ import annotations

import threading
import time

import jax
import jax.numpy as jnp
import numpy as np

from bridge.twist import Publisher, Subscriber
from learners import eeg_train as ET
from learners.networks.eeg_decoders import make_decoder
from mjx_models.diffdrive import DiffDrive
from tasks import bci_drive as BD
from tasks import eeg_preprocess as PP
from tasks.eeg import Trials


def make_window_decoder(fitted: ET.Fitted, fold: int, hparams=()):
    """numpy (22, W) raw µV window → (class, probabilities (4,)): filter, fold's standardisation, network."""
    model = make_decoder(fitted.name, adjacency=fitted.adjacency, **dict(hparams))
    variables = ET.unstack(fitted.variables, fold)
    mean, std = fitted.mean[fold], fitted.std[fold]
    net = jax.jit(lambda v, x: jax.nn.softmax(model.apply(v, x[None], train=False)[0]))

    def decode(window: np.ndarray):
        x = (PP.filter_trials(window) - mean[:, None]) / std[:, None]
        p = np.asarray(net(variables, jnp.asarray(x, jnp.float32)))
        return int(p.argmax()), p

    return decode


def _robot_node(port: int, n_messages: int, robot: DiffDrive, poses: list, errors: list) -> None:
    try:
        sub = Subscriber(port)
        step = BD.step_fn(robot)
        state, ctrl = BD.start(robot)
        poses.append(np.asarray(BD.pose(state)))
        for _ in range(n_messages):
            msg = sub.receive()
            state, ctrl = step(state, ctrl, jnp.array([msg.linear_x, msg.angular_z], jnp.float32))
            poses.append(np.asarray(BD.pose(state)))
        sub.close()
    except Exception as e:  # surfaced by run()
        errors.append(e)


def run(fitted: ET.Fitted, fold: int, trials: Trials, out) -> dict:
    from exolab import bci_plots

    robot = DiffDrive()
    dt = robot.config.ctrl_dt
    decode = make_window_decoder(fitted, fold)
    decode(trials.x[0])  # compile before timing
    decoded, latency = [], []
    for x in trials.x:
        t0 = time.perf_counter()
        decoded.append(decode(x)[0])
        latency.append(time.perf_counter() - t0)
    plans = [BD.twists(c, dt) for c in decoded]
    n_msgs = sum(len(p) for p in plans)
    pub = Publisher()
    poses, errors = [], []
    node = threading.Thread(target=_robot_node, args=(pub.port, n_msgs, robot, poses, errors), daemon=True)
    node.start()
    pub.wait_for_subscribers(1)
    for plan in plans:
        for v, w in plan:
            pub.publish(v, w)
    node.join(timeout=600)
    pub.close()
    if errors:
        raise RuntimeError(f"the robot node failed: {errors[0]}") from errors[0]
    path = np.array(poses)  # (n_msgs + 1, 3)
    bounds = np.cumsum([0] + [len(p) for p in plans])
    moved = [{"command": BD.COMMANDS[c], "distance_m": float(np.linalg.norm(path[b1, :2] - path[b0, :2])),
              "turn_rad": float(np.angle(np.exp(1j * (path[b1, 2] - path[b0, 2]))))}
             for c, b0, b1 in zip(decoded, bounds[:-1], bounds[1:], strict=True)]
    step = BD.step_fn(robot)  # the robot node's compiled step, reused for the true commands' path
    state, ctrl = BD.start(robot)
    ideal = [np.asarray(BD.pose(state))]
    for c in trials.y:
        for tw in BD.twists(int(c), dt):
            state, ctrl = step(state, ctrl, jnp.asarray(tw))
            ideal.append(np.asarray(BD.pose(state)))
    ideal = np.array(ideal)
    bci_plots.demo_path(out / "demo_path.png", path, bounds, decoded, ideal, trials.y)
    fwd = [m["distance_m"] for m in moved if m["command"] == "forward"]
    turns = [abs(m["turn_rad"]) for m in moved if m["command"].startswith("turn")]
    result = {"true": [BD.COMMANDS[c] for c in trials.y], "decoded": [BD.COMMANDS[c] for c in decoded],
              "correct": float(np.mean(np.array(decoded) == trials.y)), "latency_ms": 1e3 * np.array(latency),
              "messages": int(n_msgs), "moves": moved, "forward_m_mean": float(np.mean(fwd)) if fwd else None,
              "turn_deg_mean": float(np.degrees(np.mean(turns))) if turns else None}
    print(f"demo: {len(decoded)} windows, {100 * result['correct']:.0f} % decoded right, processing + inference "
          f"{np.median(result['latency_ms']):.1f} ms per window (median); {n_msgs} twist messages; forward "
          f"moves {result['forward_m_mean'] or float('nan'):.3f} m, "
          f"turns {result['turn_deg_mean'] or float('nan'):.1f}° "
          "(mean)")
    return result
