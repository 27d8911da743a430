"""Motor-imagery class → robot command → `cmd_vel` twists → `diffdrive` in MJX with a velocity controller.

Commands: left hand → turn left 90°, right hand → turn right 90°, feet → forward 0.5 m, tongue → stop.
`twists(command)` (n, 2) is the stream of (linear x m/s, angular z rad/s) set-points at the robot's control
rate that carries out one command: forward at 0.2 m/s for 2.5 s, turn at π/4 rad/s for 2 s, stop = zero for
1 s, each followed by 0.5 s of zero so the robot comes to rest. `VelocityController` turns a twist into wheel
speeds: inverse kinematics plus a PI correction on the measured forward speed and yaw rate; a zero twist
brakes (wheel speeds 0, integral reset).
`drive(robot, state, twists)` runs the jitted closed loop over a twist stream (`lax.scan`) and returns the
path (n, 3) of (x, y, yaw).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from mjx_models.diffdrive import DiffDrive, yaw_from_quat

COMMANDS = ("turn_left", "turn_right", "forward", "stop")  # index = motor-imagery class
FORWARD_M, TURN_RAD = 0.5, np.pi / 2
SPEED_MPS, TURN_RATE = 0.2, np.pi / 4
STOP_S, SETTLE_S = 1.0, 0.5


def twists(command: int, dt: float) -> np.ndarray:
    """(n, 2) set-points (linear x, angular z) that execute command 0..3 at control period dt s."""
    name = COMMANDS[command]
    if name == "forward":
        hold, v, w = FORWARD_M / SPEED_MPS, SPEED_MPS, 0.0
    elif name in ("turn_left", "turn_right"):
        hold, v, w = TURN_RAD / TURN_RATE, 0.0, TURN_RATE * (1 if name == "turn_left" else -1)
    else:
        hold, v, w = STOP_S, 0.0, 0.0
    n_move, n_rest = int(round(hold / dt)), int(round(SETTLE_S / dt))
    return np.concatenate([np.tile([v, w], (n_move, 1)), np.zeros((n_rest, 2))]).astype(np.float32)


@dataclasses.dataclass(frozen=True)
class VelocityController:
    kp: float = 6.0  # extra (m/s or rad/s) of command per unit of rate error, on top of the feed-forward
    ki: float = 40.0

    def __call__(self, robot: DiffDrive, obs, twist, integral):
        """obs: the robot's observation; twist (2,); integral (2,) → wheel speeds (2,), new integral."""
        c = robot.config
        measured = obs[4:6]  # forward speed, yaw rate
        err = twist - measured
        integral = integral + err * c.ctrl_dt
        v, w = twist + self.kp * err + self.ki * integral
        r, half = c.wheel_radius_m, c.track_m / 2
        wheels = jnp.stack([(v - w * half) / r, (v + w * half) / r])
        still = jnp.all(twist == 0)  # a zero twist brakes: wheels to zero, integral reset (no wind-up drift)
        return jnp.where(still, 0.0, wheels), jnp.where(still, 0.0, integral)


def pose(state) -> jax.Array:
    """(x, y, yaw) of a diffdrive state."""
    return jnp.concatenate([state.data.qpos[:2], yaw_from_quat(state.data.qpos[3:7])[None]])


def make_drive(robot: DiffDrive, controller: VelocityController = VelocityController()):
    """Jitted `drive(state, integral, twists (n, 2)) -> (state, integral, path (n, 3))`."""
    model = robot.mjx_model

    def step(carry, twist):
        state, integral = carry
        wheels, integral = controller(robot, state.obs, twist, integral)
        state = robot.step_with(model, state, wheels)
        return (state, integral), pose(state)

    @jax.jit
    def drive(state, integral, tw):
        (state, integral), path = jax.lax.scan(step, (state, integral), tw)
        return state, integral, path

    return drive


def step_fn(robot: DiffDrive, controller: VelocityController = VelocityController()):
    """Jitted single control period `(state, integral, twist (2,)) -> (state, integral)` for a live stream."""
    model = robot.mjx_model

    @jax.jit
    def step(state, integral, twist):
        wheels, integral = controller(robot, state.obs, twist, integral)
        return robot.step_with(model, state, wheels), integral

    return step


def start(robot: DiffDrive, key=None):
    """A robot at the origin facing +x (reset's random heading and target replaced), zero PI integral."""
    state = robot.reset(jax.random.PRNGKey(0) if key is None else key)
    data = state.data.replace(qpos=state.data.qpos.at[3:7].set(jnp.array([1.0, 0.0, 0.0, 0.0])))
    state = robot.step(state.replace(data=data), jnp.zeros(2, jnp.float32))  # one still period: fresh obs
    return state, jnp.zeros(2, jnp.float32)
