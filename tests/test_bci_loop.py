"""The command loop: twist messages, the loopback publish/subscribe bridge, and diffdrive executing commands."""

from __future__ import annotations

import struct
import threading

import jax.numpy as jnp
import numpy as np
import pytest

from bridge.twist import FORMAT, SIZE, Publisher, Subscriber, Twist
from mjx_models.diffdrive import DiffDrive
from tasks import bci_drive as BD


def test_twist_message_format_is_ros_readable():
    m = Twist(0.2, -0.5, seq=7, stamp=1.25)
    data = m.pack()
    assert len(data) == SIZE == 64
    magic, seq, stamp, lx, ly, lz, ax, ay, az = struct.unpack(FORMAT, data)  # what a ROS node would do
    assert (magic, seq, stamp, lx, ly, lz, ax, ay, az) == (b"TWST", 7, 1.25, 0.2, 0, 0, 0, 0, -0.5)
    assert Twist.unpack(data) == m
    with pytest.raises(ValueError, match="magic"):
        Twist.unpack(b"XXXX" + data[4:])
    with pytest.raises(ValueError, match="64 bytes"):
        Twist.unpack(data[:10])


def test_publish_subscribe_on_loopback():
    pub = Publisher()
    subs = [Subscriber(pub.port, timeout_s=2.0) for _ in range(2)]
    pub.wait_for_subscribers(2)
    sent = [pub.publish(0.1 * i, -0.2 * i) for i in range(50)]
    for sub in subs:
        got = [sub.receive() for _ in range(50)]
        assert [g.seq for g in got] == list(range(50))
        assert [(g.linear_x, g.angular_z) for g in got] == [(s.linear_x, s.angular_z) for s in sent]
    subs[0].close()
    pub.publish(0.0, 0.0)  # a subscriber that went away is dropped, the others still get messages
    assert subs[1].receive().seq == 50
    pub.close()
    with pytest.raises(ConnectionError):
        subs[1].receive()


def test_stalled_stream_times_out():
    pub = Publisher()
    sub = Subscriber(pub.port, timeout_s=0.2)
    pub.wait_for_subscribers(1)
    with pytest.raises(TimeoutError):
        sub.receive()
    pub.close()
    with pytest.raises(TimeoutError, match="subscribers"):
        Publisher().wait_for_subscribers(1, timeout_s=0.05)


def _stream(step, state, integral, plan):
    """Publish `plan` over loopback; a robot-node thread steps the robot once per received message."""
    pub = Publisher()
    out = []

    def node():
        sub = Subscriber(pub.port)
        st, it = state, integral
        for _ in range(len(plan)):
            m = sub.receive()
            st, it = step(st, it, jnp.array([m.linear_x, m.angular_z]))
        out.append((st, it))

    th = threading.Thread(target=node)
    th.start()
    pub.wait_for_subscribers(1)
    for v, w in plan:
        pub.publish(v, w)
    th.join(timeout=300)
    pub.close()
    assert out, "the robot node did not finish"
    return out[0]


def test_commands_move_the_robot_over_the_twist_stream():
    """forward 0.5 m ± 2 cm straight ahead; left/right turns rotate the right way by 90° ± 3° in place (the
    controller closes the heading loop); stop stays put. The robot node receives every command as twists over
    the loopback bridge."""
    robot = DiffDrive()
    step = BD.step_fn(robot)  # one compile for the whole test
    state, integral = BD.start(robot)
    start = np.asarray(BD.pose(state))
    np.testing.assert_allclose(start, 0.0, atol=1e-3)
    moves = {}
    for c in (2, 0, 1, 3):
        state, integral = _stream(step, state, integral, BD.twists(c, robot.config.ctrl_dt))
        end = np.asarray(BD.pose(state))
        assert np.isfinite(end).all()
        moves[BD.COMMANDS[c]] = end - start
        start = end
    fwd = moves["forward"]
    assert abs(fwd[0] - BD.FORWARD_M) < 0.02 and abs(fwd[1]) < 0.02 and abs(fwd[2]) < np.radians(3)
    assert abs(moves["turn_left"][2] - np.radians(90)) < np.radians(3)
    assert abs(moves["turn_right"][2] + np.radians(90)) < np.radians(3)
    for mv in ("turn_left", "turn_right"):
        assert np.linalg.norm(moves[mv][:2]) < 0.03  # turning in place
    assert np.abs(moves["stop"]).max() < 0.01
    assert step._cache_size() == 1  # the jitted start's state and the step's own outputs: one compile


def test_a_blocked_robot_accumulates_a_bounded_residual():
    """Odometry that does not move (a robot against a wall) while a forward-and-turn twist plays: the residuals
    stop at their bounds, and a zero twist afterwards still drives (finishing the residual) rather than braking."""
    robot = DiffDrive()
    ctl = BD.VelocityController()
    obs = jnp.zeros(8).at[2].set(1.0)  # at rest, heading 0
    ctrl = jnp.zeros(2)
    for _ in range(200):
        wheels, ctrl = ctl(robot, obs, jnp.array([0.2, 0.5]), ctrl)
    assert abs(float(ctrl[0])) == pytest.approx(ctl.max_residual_m)
    assert abs(float(ctrl[1])) == pytest.approx(ctl.max_residual_rad)
    wheels, _ = ctl(robot, obs, jnp.zeros(2), ctrl)
    assert np.all(np.isfinite(np.asarray(wheels))) and np.abs(np.asarray(wheels)).max() > 0
