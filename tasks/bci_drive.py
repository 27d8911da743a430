"""Motor-imagery class → robot command → `cmd_vel` twists → `diffdrive` in MJX with a velocity controller.

Commands: left hand → turn left 90°, right hand → turn right 90°, feet → forward 0.5 m, tongue → stop.
`twists(command)` (n, 2) is the stream of (linear x m/s, angular z rad/s) set-points at the robot's control
rate that carries out one command: forward at 0.2 m/s for 2.5 s, turn at π/4 rad/s for 2 s, stop = zero for
1 s, each followed by 0.5 s of zero so the robot comes to rest. `VelocityController` turns a twist into wheel
speeds: inverse kinematics, a P correction on the measured forward speed and yaw rate, and an I term on the
residual distance and heading (the integrated set-points against odometry and the measured heading), so
distance and heading loops are closed; a zero twist finishes the residual, then brakes.
`drive(robot, state, twists)` runs the jitted closed loop over a twist stream (`lax.scan`) and returns the
path (n, 3) of (x, y, yaw).
"""

from __future__ import annotations

import dataclasses
import functools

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
    # gains against MJX diffdrive's wheel servos at 20 Hz (a sweep of kp 0–6, ki 2–40 on a command sequence:
    # the former kp 6 / ki 40 on rates chattered between the wheel-speed limits and turned 76–92°)
    kp: float = 0.5  # extra (m/s or rad/s) of command per unit of rate error, on top of the feed-forward
    ki: float = 4.0  # extra command per unit of residual distance (m) or heading (rad)
    settled_m: float = 0.003  # a zero twist brakes once both residuals are within these
    settled_rad: float = float(np.radians(0.5))
    max_residual_m: float = 0.1  # residuals are bounded, so a blocked robot does not lunge once freed
    max_residual_rad: float = 0.5

    def __call__(self, robot: DiffDrive, obs, twist, ctrl):
        """obs: the robot's observation; twist (2,); ctrl (2,) → wheel speeds (2,), new ctrl.

        ctrl = (forward residual m, heading reference rad): the residual is ∫ (set-point − measured forward
        speed) dt; the heading reference integrates the yaw-rate set-points and is compared with the measured
        heading. The PI law drives both residuals to zero while a twist plays and keeps doing so under a zero
        twist, so a command's distance and angle are completed even if the robot lagged or coasted; once both
        are within (settled_m, settled_rad) a zero twist brakes (wheels 0, reference = current heading). Both
        residuals are clipped to (max_residual_m, max_residual_rad)."""
        c = robot.config
        measured = obs[4:6]  # forward speed, yaw rate
        yaw = jnp.arctan2(obs[3], obs[2])
        fwd = jnp.clip(ctrl[0] + (twist[0] - measured[0]) * c.ctrl_dt, -self.max_residual_m, self.max_residual_m)
        heading = jnp.angle(jnp.exp(1j * (ctrl[1] + twist[1] * c.ctrl_dt - yaw)))  # wrapped to (−π, π]
        heading = jnp.clip(heading, -self.max_residual_rad, self.max_residual_rad)
        ref = yaw + heading
        v, w = twist + self.kp * (twist - measured) + self.ki * jnp.stack([fwd, heading])
        r, half = c.wheel_radius_m, c.track_m / 2
        wheels = jnp.stack([(v - w * half) / r, (v + w * half) / r])
        brake = jnp.all(twist == 0) & (jnp.abs(fwd) < self.settled_m) & (jnp.abs(heading) < self.settled_rad)
        return jnp.where(brake, 0.0, wheels), jnp.where(brake, jnp.stack([0.0, yaw]), jnp.stack([fwd, ref]))


def pose(state) -> jax.Array:
    """(x, y, yaw) of a diffdrive state."""
    return jnp.concatenate([state.data.qpos[:2], yaw_from_quat(state.data.qpos[3:7])[None]])


def make_drive(robot: DiffDrive, controller: VelocityController = VelocityController()):
    """Jitted `drive(state, ctrl, twists (n, 2)) -> (state, ctrl, path (n, 3))`."""
    model = robot.mjx_model

    def step(carry, twist):
        state, ctrl = carry
        wheels, ctrl = controller(robot, state.obs, twist, ctrl)
        state = robot.step_with(model, state, wheels)
        return (state, ctrl), pose(state)

    @jax.jit
    def drive(state, ctrl, tw):
        (state, ctrl), path = jax.lax.scan(step, (state, ctrl), tw)
        return state, ctrl, path

    return drive


@functools.cache
def step_fn(robot: DiffDrive, controller: VelocityController = VelocityController()):
    """Jitted single control period `(state, ctrl, twist (2,)) -> (state, ctrl)` for a live stream (one per robot
    and controller: callers share its compilation)."""
    model = robot.mjx_model

    @jax.jit
    def step(state, ctrl, twist):
        wheels, ctrl = controller(robot, state.obs, twist, ctrl)
        return robot.step_with(model, state, wheels), ctrl

    return step


def start(robot: DiffDrive, key=None):
    """A robot at the origin facing +x (reset's random heading and target replaced) and the controller state
    at rest there (zero residual, heading reference 0). Jitted (once per robot): run eagerly, MJX's reset and
    step dispatch op by op, several times slower than compiling them, and `step_fn` would then compile a
    second time, for jitted inputs after eager ones."""
    return _start_fn(robot)(jax.random.PRNGKey(0) if key is None else key)


@functools.cache
def _start_fn(robot: DiffDrive):
    @jax.jit
    def f(key):
        state = robot.reset(key)
        data = state.data.replace(qpos=state.data.qpos.at[3:7].set(jnp.array([1.0, 0.0, 0.0, 0.0])))
        state = robot.step(state.replace(data=data), jnp.zeros(2, jnp.float32))  # one still period: fresh obs
        return state, jnp.zeros(2, jnp.float32)

    return f
