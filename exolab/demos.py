"""Scripted closed-loop rollouts of every robot: what `exolab simulate` runs and plots.

Each demo builds a batch (users, payloads, targets or episodes), runs one jitted
`lax.scan` of `vmap`ped steps, and returns a `Demo` of numpy arrays:
`series[name]` has shape (T, B, ...) and `time` shape (T,) in seconds.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from mjx_models import elbow1, exo3, fes_elbow, laparoscope, load


@dataclasses.dataclass
class Demo:
    model: str
    description: str
    time: np.ndarray  # (T,) s
    series: dict[str, np.ndarray]  # name -> (T, B, ...)
    labels: list[str]  # one per batch member
    summary: dict[str, float]  # headline numbers, units in the key
    batch: int
    steps: int
    wall_s: float
    finite: bool
    extra: dict = dataclasses.field(default_factory=dict)
    robot: object = None


def _run(fn, *args):
    """Compile and run `fn(*args)`; return (numpy outputs, wall seconds of the run after compiling)."""
    compiled = jax.jit(fn).lower(*args).compile()
    t0 = time.perf_counter()
    out = jax.block_until_ready(compiled(*args))
    return jax.tree.map(np.asarray, out), time.perf_counter() - t0


def _min_jerk(t, t0, t1, a, b):
    s = jnp.clip((t - t0) / (t1 - t0), 0.0, 1.0)
    return a + (b - a) * (10 * s**3 - 15 * s**4 + 6 * s**5)


def demo_exo3(seconds: float = 4.0, n_users: int = 4) -> Demo:
    """PD + gravity compensation (Kp=32, Kd=4.5) tracking a minimum-jerk reach for users of the cohort."""
    robot = exo3.Exo3()
    heights = np.linspace(156, 186, n_users)
    masses = np.linspace(48, 92, n_users)
    model, in_axes = exo3.users(robot, heights, masses)
    T = int(round(seconds / robot.dt))
    goal = jnp.deg2rad(jnp.array([60.0, 30.0, 60.0]))
    start = jnp.deg2rad(jnp.asarray(robot.config.init_qpos_deg))

    def one_user(m, key):
        s = robot.reset_with(m, key)

        def body(s, t):
            q_ref = jnp.where(t < seconds / 2, _min_jerk(t, 0.2, 1.2, start, goal), _min_jerk(t, 2.2, 3.2, goal, start))
            a = robot.pd_control(m, s, q_ref)
            s = robot.step_with(m, s, a)
            return s, (s.data.qpos, q_ref, s.obs[15:18], s.obs[6:9])

        return jax.lax.scan(body, s, jnp.arange(T) * robot.dt)[1]

    keys = jax.random.split(jax.random.PRNGKey(0), n_users)
    (q, q_ref, pressure, gyro), wall = _run(jax.vmap(one_user, in_axes=(in_axes, 0)), model, keys)
    q, q_ref, pressure, gyro = (np.swapaxes(x, 0, 1) for x in (q, q_ref, pressure, gyro))
    err = np.rad2deg(np.sqrt(np.mean((q - q_ref) ** 2)))
    return Demo(
        "exo3", "PD + gravity compensation (Kp=32, Kd=4.5) tracking a reach to (60°, 30°, 60°) and back",
        np.arange(1, T + 1) * robot.dt,
        {"q_deg": np.rad2deg(q), "q_ref_deg": np.rad2deg(q_ref), "pressure_psi": pressure, "gyro_biceps_dps": gyro},
        [f"{h:.0f} cm, {m:.0f} kg" for h, m in zip(heights, masses, strict=True)],
        {"tracking_rmse_deg": float(err), "peak_pressure_psi": float(np.abs(pressure).max())},
        n_users, T, wall, bool(np.all(np.isfinite(q))), robot=robot,
    )


def demo_elbow1(seconds: float = 8.0) -> Demo:
    """The 4-condition transparency test: admittance control on/off × payload 0 / 1.1 kg.

    The wearer tracks a 0.5 Hz flexion/extension (20°–100°) with a PD muscle model;
    reported: RMS interaction torque per condition.
    """
    robot = elbow1.Elbow1()
    payload = jnp.array([0.0, 1.1, 0.0, 1.1])
    control_on = jnp.array([1.0, 1.0, 0.0, 0.0])
    model, in_axes = elbow1.payloads(robot, payload)
    T = int(round(seconds / robot.dt))
    c = robot.config

    def one(m, m_p, on):
        s = robot.reset_with(m, jax.random.PRNGKey(0))
        params = elbow1.default_admittance(m_p)

        def body(carry, t):
            s, filt = carry
            ref = jnp.deg2rad(60.0 - 40.0 * jnp.cos(2 * jnp.pi * 0.5 * t))
            ref_d = jnp.deg2rad(40.0 * 2 * jnp.pi * 0.5 * jnp.sin(2 * jnp.pi * 0.5 * t))
            th_h, om_h = s.obs[2], s.obs[3]
            own_gravity = 9.81 * c.forearm_mass_kg * c.forearm_com_m * jnp.sin(th_h)
            tau_h = 20.0 * (ref - th_h) + 1.0 * (ref_d - om_h) + own_gravity
            s = elbow1.with_human_torque(s, tau_h)
            current, filt = robot.admittance_controller(params, filt, s.obs)
            s = robot.step_with(m, s, on * current)
            return (s, filt), (s.obs[0], s.obs[2], s.obs[4], s.obs[5], ref)

        return jax.lax.scan(body, (s, robot.admittance_init()), jnp.arange(T) * robot.dt)[1]

    out, wall = _run(jax.vmap(one, in_axes=(in_axes, 0, 0)), model, payload, control_on)
    th, th_h, tau, cur, ref = (np.swapaxes(x, 0, 1) for x in out)
    moving = slice(int(1.0 / robot.dt), None)
    rms = np.sqrt(np.mean(tau[moving] ** 2, axis=0))
    labels = [f"control {'on' if o else 'off'}, {p:.1f} kg" for o, p in zip(control_on, payload, strict=True)]
    return Demo(
        "elbow1", "transparency test: the wearer flexes 20°–100° at 0.5 Hz; admittance on/off × 0/1.1 kg",
        np.arange(1, T + 1) * robot.dt,
        {"exo_deg": np.rad2deg(th), "human_deg": np.rad2deg(th_h), "ref_deg": np.rad2deg(ref),
         "interaction_nm": tau, "current_a": cur},
        labels,
        {f"rms_interaction_nm[{lab}]": float(r) for lab, r in zip(labels, rms, strict=True)},
        4, T, wall, bool(np.all(np.isfinite(th))), robot=robot,
    )


def demo_fes_elbow(seconds: float = 6.0) -> Demo:
    """Constant triceps stimulation at four pulse widths, then a biceps spasm at 3 s."""
    robot = fes_elbow.FesElbow()
    pw = jnp.array([100.0, 200.0, 300.0, 400.0])
    T = int(round(seconds / robot.dt))

    def one(p):
        s = robot.reset(jax.random.PRNGKey(0))

        def body(s, t):
            s = fes_elbow.with_disturbance(s, fes_elbow.spasm_torque(t, 3.0, 0.5, -3.0))
            s = robot.step(s, jnp.stack([0.0, p]))
            return s, (s.obs[0], s.obs[3:5], s.obs[5:7])

        return jax.lax.scan(body, s, jnp.arange(T) * robot.dt)[1]

    (phi, act, fit), wall = _run(jax.vmap(one), pw)
    phi, act, fit = (np.swapaxes(x, 0, 1) for x in (phi, act, fit))
    k = int(2.9 / robot.dt)
    return Demo(
        "fes_elbow", "triceps stimulation at 100–400 µs from the relaxed 120°, spasm (−3 N·m, 0.5 s) at 3 s",
        np.arange(1, T + 1) * robot.dt,
        {"angle_deg": np.rad2deg(phi), "activation": act, "fitness": fit},
        [f"triceps {p:.0f} µs" for p in pw],
        {f"angle_at_2.9s_deg[{p:.0f}us]": float(np.rad2deg(phi[k, i])) for i, p in enumerate(pw)},
        4, T, wall, bool(np.all(np.isfinite(phi))), robot=robot,
    )


def demo_laparoscope(seconds: float = 6.0, n: int = 8) -> Demo:
    """Joint-space P control to random reachable targets."""
    robot = laparoscope.Laparoscope()
    T = int(round(seconds / robot.dt))

    def one(key):
        s = robot.reset(key)

        def body(s, _):
            s = robot.step(s, 2.0 * (s.info["target_qpos"] - s.data.qpos))
            return s, (s.metrics["distance"], s.data.qpos)

        return jax.lax.scan(body, s, None, length=T)[1]

    (dist, q), wall = _run(jax.vmap(one), jax.random.split(jax.random.PRNGKey(0), n))
    dist, q = np.swapaxes(dist, 0, 1), np.swapaxes(q, 0, 1)
    return Demo(
        "laparoscope", "joint-space P control (2 /s) to random reachable targets",
        np.arange(1, T + 1) * robot.dt,
        {"distance_mm": dist * 1000, "roll_deg": np.rad2deg(q[..., 0]), "pitch_deg": np.rad2deg(q[..., 1]),
         "insertion_mm": q[..., 2] * 1000},
        [f"target {i}" for i in range(n)],
        {
            "final_distance_mm_mean": float(dist[-1].mean() * 1000),
            "reached_within_15mm": float((dist[-1] < 0.015).mean()),
        },
        n, T, wall, bool(np.all(np.isfinite(q))), robot=robot,
    )


def demo_diffdrive(seconds: float = 20.0, n: int = 6, n_obstacles: int = 5) -> Demo:
    """Go-to-goal unicycle control (no obstacle avoidance) in a field of obstacles."""
    robot = load("diffdrive", config_overrides={"n_obstacles": n_obstacles})
    c = robot.config
    T = int(round(seconds / robot.dt))

    def one(key):
        s = robot.reset(key)

        def body(s, _):
            o = s.obs
            heading = jnp.arctan2(o[3], o[2])
            err = jnp.arctan2(o[7], o[6]) - heading
            err = jnp.arctan2(jnp.sin(err), jnp.cos(err))
            dist = jnp.linalg.norm(o[6:8])
            v = jnp.clip(0.6 * dist, 0.0, 0.2) * jnp.cos(err).clip(0.0)
            w = 2.0 * err
            left = (v - w * c.track_m / 2) / c.wheel_radius_m
            right = (v + w * c.track_m / 2) / c.wheel_radius_m
            s = robot.step(s, jnp.stack([left, right]))
            return s, (s.data.qpos[:2], s.metrics["distance"], s.metrics["collision"])

        final, out = jax.lax.scan(body, s, None, length=T)
        return out, s.data.mocap_pos[:, :2]

    ((xy, dist, coll), mocap), wall = _run(jax.vmap(one), jax.random.split(jax.random.PRNGKey(0), n))
    xy, dist, coll = (np.swapaxes(x, 0, 1) for x in (xy, dist, coll))
    return Demo(
        "diffdrive", f"go-to-goal unicycle control, {n_obstacles} obstacles (no avoidance)",
        np.arange(1, T + 1) * robot.dt,
        {"xy_m": xy, "distance_m": dist, "collision": coll},
        [f"episode {i}" for i in range(n)],
        {"final_distance_m_mean": float(dist[-1].mean()), "collision_fraction": float(coll.mean())},
        n, T, wall, bool(np.all(np.isfinite(xy))),
        extra={"mocap_xy": mocap, "obstacle_radius_m": c.obstacle_radius_m, "body_radius_m": c.body_radius_m},
        robot=robot,
    )


DEMOS = {
    "exo3": demo_exo3,
    "elbow1": demo_elbow1,
    "fes_elbow": demo_fes_elbow,
    "laparoscope": demo_laparoscope,
    "diffdrive": demo_diffdrive,
}
