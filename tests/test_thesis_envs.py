"""The thesis's laparoscope (§3.2.1, eq. 3.1.2) and car (appendix B) environments, a test per rule, and the shaped
variants (`lap_reach_shaped`, `car_nav_shaped`) unchanged against frozen copies of the code before the thesis
variants. The readings of the converted text are on docs/s4_laparoscope.md, "The thesis's environments"."""

import math
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import robot_for
from mujoco import mjx

from tasks.rl import make
from tasks.rl.base import Env, State, count_step, episode_info
from tasks.rl.car_nav import CarNavThesis, collision_level, thesis_car_reward
from tasks.rl.lap_reach import DEPTHS, REGIONS, THESIS_REGIONS, LapReach, thesis_reward

_CACHE = {}


def cached(name, build):
    if name not in _CACHE:
        _CACHE[name] = build()
    return _CACHE[name]


def lap():
    return cached("lap", lambda: make("lap_reach"))


def lap_step():
    return cached("lap_step", lambda: jax.jit(lap().step))


def car():
    return cached("car", lambda: make("car_nav"))


def car_step():
    return cached("car_step", lambda: jax.jit(car().step))


def car_reset_to():
    return cached("car_reset_to", lambda: jax.jit(car().reset_to))


def _finite(tree):
    leaves = [x for x in jax.tree.leaves(tree) if jnp.issubdtype(x.dtype, jnp.floating)]
    return all(np.all(np.isfinite(np.asarray(x))) for x in leaves)


# ---------------------------------------------------------------- the formulas on hand-made numbers (no simulator)

def test_lap_reward_is_eq_3_1_2():
    r = lambda d, prev: float(thesis_reward(jnp.float32(d), jnp.float32(prev)))  # noqa: E731
    assert r(0.10, 0.11) == pytest.approx(0.05 + 0.1 * math.exp(-0.10))  # closer
    assert r(0.10, 0.10) == pytest.approx(0.05 + 0.1 * math.exp(-0.10))  # d_t ≤ d_{t−1}: a tie counts as closer
    assert r(0.10, 0.09) == pytest.approx(-0.05)  # farther
    assert r(0.015, 0.5) == 200.0 and r(0.0, 0.0) == 200.0  # within 15 mm (≤): 200, not 200 + the progress term
    assert r(0.0151, 0.0152) == pytest.approx(0.05 + 0.1 * math.exp(-0.0151))
    assert r(0.01, 0.005) == 200.0  # inside the target even while moving away


def test_car_reward_is_appendix_b():
    def r(d, prev, level=0.0, term=False):
        return float(thesis_car_reward(jnp.float32(d), jnp.float32(prev), jnp.float32(level), jnp.bool_(term)))

    assert r(1.0, 1.1) == pytest.approx(0.05 * (2.7 - 1.0))
    assert r(1.0, 1.0) == pytest.approx(0.05 * 1.7)  # tie: d_t ≤ d_{t−1}
    assert r(1.0, 0.9) == pytest.approx(-0.04)
    assert r(0.05, 0.02) == 80.0 and r(0.0, 0.1) == 80.0
    assert r(1.0, 1.1, level=2.0) == pytest.approx(-1.0 + 0.05 * 1.7)  # −0.5 · Col
    assert r(1.0, 0.9, level=1.0) == pytest.approx(-0.54)
    assert r(0.03, 0.04, level=1.0) == pytest.approx(79.5)
    assert r(0.03, 0.04, level=2.0, term=True) == -50.0 and r(1.0, 1.1, term=True) == -50.0


def test_collision_level_is_the_overlap_depth_band():
    lv = lambda *c: float(collision_level(jnp.asarray(c, jnp.float32)))  # noqa: E731
    assert lv(0.3, 0.05) == 0.0 and lv(0.0) == 0.0  # free, and just touching (no overlap)
    assert lv(-0.001) == 1.0 and lv(-0.02) == 1.0  # 0 < p ≤ 0.02 m
    assert lv(-0.021) == 2.0 and lv(-0.05) == 2.0  # 0.02 < p ≤ 0.05 m
    assert lv(-0.051) == 3.0 and lv(-0.19) == 3.0  # critical
    assert lv(0.4, -0.03, -0.01) == 2.0  # the deepest overlap counts
    assert float(collision_level(jnp.zeros((0,), jnp.float32))) == 0.0  # no obstacles


# ---------------------------------------------------------------- laparoscope

def test_lap_reach_default_is_the_thesis_variant_and_jits():
    env = lap()
    assert env.variant == "thesis" and env.episode_steps == 1400 and env.reach_m == 0.015
    assert LapReach().variant == "thesis" and make("lap_reach_shaped").variant == "shaped"
    s = jax.jit(env.reset)(jax.random.PRNGKey(0))
    assert s.obs.shape == (9,) and s.obs.dtype == jnp.float32
    for a in jax.random.uniform(jax.random.PRNGKey(1), (5, 3), minval=-1.5, maxval=1.5):
        s = lap_step()(s, a)
        assert s.obs.shape == (9,) and s.reward.shape == () and s.done.shape == () and _finite(s)
        assert s.reward.dtype == jnp.float32
    assert int(s.info["step_count"]) == 5 and float(s.done) == 0.0


def test_lap_reward_in_the_environment_is_eq_3_1_2():
    env, step = lap(), lap_step()
    s = jax.jit(env.reset)(jax.random.PRNGKey(2))
    a = jnp.array([0.3, -0.2, 0.5])
    for prev in (float(s.info["distance"]), 10.0, 0.0):  # as it is, "was far" (closer), "was at it" (farther)
        n = step(s.replace(info={**s.info, "distance": jnp.float32(prev)}), a)
        d = float(n.info["distance"])
        assert d == pytest.approx(float(jnp.linalg.norm(n.obs[:3] - n.obs[3:6])))
        want = 200.0 if d <= 0.015 else (0.05 + 0.1 * math.exp(-d) if d <= prev else -0.05)
        assert float(n.reward) == pytest.approx(want, rel=1e-6)
    assert 0.015 < d and float(n.reward) == pytest.approx(-0.05)


def test_lap_no_early_termination_the_episode_runs_its_full_length():
    env = lap()
    q0 = jnp.asarray(env.robot.config.init_qpos, jnp.float32)  # the target at the tip's start: reached at once

    def run(q):
        s = env._start(q)

        def body(s, _):
            s = env.step(s, jnp.zeros(3))
            return s, (s.reward, s.done, s.info["truncation"], s.info["reached"])

        return jax.lax.scan(body, s, None, length=env.episode_steps + 1)[1]

    reward, done, trunc, reached = (np.asarray(x) for x in jax.jit(run)(q0))
    n = env.episode_steps
    assert np.all(reached[:n] == 1.0) and np.all(reward[:n] == 200.0)  # in the target all episode long
    assert np.all(done[: n - 1] == 0.0), np.flatnonzero(done)  # reaching never ends it
    assert done[n - 1] == 1.0 and trunc[n - 1] == 1.0  # only the step limit, as a truncation


def test_lap_thesis_regions_split_quadrants_by_insertion_depth():
    env = lap()
    assert env.regions == THESIS_REGIONS and len(THESIS_REGIONS) == 8
    assert THESIS_REGIONS == tuple(f"{q} {d}" for q in REGIONS for d in DEPTHS)
    lo, hi = env.robot.config.target_range[2]
    mid = 0.5 * (lo + hi)
    keys = jax.random.split(jax.random.PRNGKey(3), 16)
    f = jax.jit(jax.vmap(lambda k, r: env.reset_in_region(k, r), in_axes=(0, None)))
    tip_z = {}
    for r, name in enumerate(env.regions):
        s = f(keys, r)
        q = np.asarray(s.pipeline_state.info["target_qpos"])
        quadrant, band = divmod(r, 2)
        assert np.all(np.sign(q[:, 0]) == (1 if quadrant // 2 else -1)), name
        assert np.all(np.sign(q[:, 1]) == (1 if quadrant % 2 else -1)), name
        if band:
            assert name.endswith("deep") and np.all((q[:, 2] >= mid - 1e-6) & (q[:, 2] <= hi + 1e-6)), q[:, 2]
        else:
            assert name.endswith("shallow") and np.all((q[:, 2] >= lo - 1e-6) & (q[:, 2] <= mid + 1e-6)), q[:, 2]
        tip_z.setdefault(band, []).append(np.asarray(s.obs[:, 2]))  # the target's z
    # the deep band's targets sit lower (further below the RCM) than the shallow band's, on average by > 4 cm
    assert np.mean(tip_z[0]) - np.mean(tip_z[1]) > 0.04


class _PreviousLapReach(Env):
    """`tasks.rl.lap_reach.LapReach` as it was before the thesis variant (commit 2cb9712), frozen."""

    discrete = False

    def __init__(self, robot, episode_steps: int = 1400, reach_m: float = 0.015):
        self.robot = robot
        self.episode_steps, self.reach_m = episode_steps, reach_m
        self.vmax = jnp.asarray(self.robot.config.max_velocity, jnp.float32)
        lo_hi = jnp.asarray(self.robot.config.target_range, jnp.float32)
        self._lo, self._hi = lo_hi[:, 0], lo_hi[:, 1]

    def _start(self, q_target):
        rs = self.robot.reset_to(self.robot.mjx_model, q_target)
        d = jnp.linalg.norm(rs.obs[:3] - rs.obs[3:6])
        zero = jnp.zeros((), jnp.float32)
        info = {**episode_info(), "distance": d, "reached": zero}
        return State(rs, rs.obs, zero, zero, {"distance": d}, info)

    def reset(self, rng):
        return self._start(jax.random.uniform(rng, (3,), minval=self._lo, maxval=self._hi))

    def reset_in_region(self, rng, region):
        u = jax.random.uniform(rng, (3,))
        signs = jnp.stack([jnp.where(region // 2 == 1, 1.0, -1.0), jnp.where(region % 2 == 1, 1.0, -1.0)])
        rp = signs * (0.1 + 0.9 * u[:2]) * self._hi[:2]
        ins = self._lo[2] + u[2] * (self._hi[2] - self._lo[2])
        return self._start(jnp.concatenate([rp, ins[None]]))

    def step(self, state, action):
        rs = self.robot.step(state.pipeline_state, jnp.clip(action, -1.0, 1.0) * self.vmax)
        d = jnp.linalg.norm(rs.obs[:3] - rs.obs[3:6])
        closer = d < state.info["distance"]
        reached = d < self.reach_m
        reward = jnp.where(closer, 0.05 + 0.1 * jnp.exp(-d), -0.05) + 200.0 * reached
        info, done = count_step({**state.info, "distance": d, "reached": reached.astype(jnp.float32)},
                                reached | (rs.done > 0), self.episode_steps)
        return State(rs, rs.obs, reward.astype(jnp.float32), done, {**state.metrics, "distance": d}, info)

    observation_size, action_size, backend = 9, 3, "mjx"


def _lap_trace(env):
    """Starts (2 random, one per quadrant, one at the target) and 25 random-action steps from each, one program."""

    def f(key):
        k0, k1, k2 = jax.random.split(key, 3)
        starts = [jax.vmap(env.reset)(jax.random.split(k0, 2)),
                  jax.vmap(env.reset_in_region)(jax.random.split(k1, 4), jnp.arange(4)),
                  jax.vmap(env._start)(jnp.asarray(env.robot.config.init_qpos, jnp.float32)[None])]
        starts = jax.tree.map(lambda *x: jnp.concatenate(x), *starts)
        actions = jax.random.uniform(k2, (25, 3), minval=-1.2, maxval=1.2)
        roll = jax.vmap(lambda s: jax.lax.scan(lambda s, a: (env.step(s, a),) * 2, s, actions)[1])
        return starts, roll(starts)

    return jax.jit(f)


def test_lap_reach_shaped_equals_the_previous_implementation():
    shaped = make("lap_reach_shaped", robot=lap().robot)
    assert shaped.regions == REGIONS and shaped.episode_steps == 1400
    old = _PreviousLapReach(lap().robot)
    key = jax.random.PRNGKey(7)
    new_t, old_t = _lap_trace(shaped)(key), _lap_trace(old)(key)
    assert jax.tree.structure(new_t) == jax.tree.structure(old_t)
    jax.tree.map(np.testing.assert_array_equal, new_t, old_t)  # bit for bit
    at = jax.tree.map(lambda x: x[-1, 0], new_t[1])  # the start at the target: +200 on the progress term, it ends
    assert float(at.done) == 1.0 and float(at.info["reached"]) == 1.0
    assert float(at.reward) in (pytest.approx(199.95), pytest.approx(200.05 + 0.1 * math.exp(-float(
        at.info["distance"]))))


# ---------------------------------------------------------------- the car of appendix B

def test_car_observation_is_23_d_as_appendix_b_lists_it():
    env = car()
    assert env.n == 7 and env.observation_size == 23 and env.action_size == 2
    s = jax.jit(env.reset)(jax.random.PRNGKey(0))
    assert s.obs.shape == (23,) and _finite(s)
    a = jnp.array([0.7, 1.4])  # clipped to [−1, 1]
    s = car_step()(s, a)
    o, data = np.asarray(s.obs), s.pipeline_state.data
    p, target = np.asarray(data.qpos[:2]), np.asarray(data.mocap_pos[0, :2])
    assert o.shape == (23,) and _finite(s) and s.reward.dtype == jnp.float32
    assert o[0] == float(collision_level(env.robot.clearances(data)))  # 0: collision information
    np.testing.assert_array_equal(o[1:3], np.float32([0.7, 1.0]))  # 1–2: the previous action
    np.testing.assert_array_equal(o[3:17], np.asarray(data.mocap_pos[1:, :2]).ravel())  # 3–16: obstacles x, y
    q = np.asarray(data.qpos[3:7])
    yaw = math.atan2(2 * (q[0] * q[3] + q[1] * q[2]), 1 - 2 * (q[2] ** 2 + q[3] ** 2))
    assert o[17] == pytest.approx(yaw, abs=1e-5)  # 17: heading
    assert o[18] == pytest.approx(math.atan2(*(target - p)[::-1]), abs=1e-5)  # 18: direction to the target
    np.testing.assert_allclose(o[19:21], p)  # 19–20: car position
    np.testing.assert_allclose(o[21:23], target)  # 21–22: target position
    assert np.all(np.abs(o[3:17]) <= 0.95) and np.all(np.abs(o[21:23]) <= 0.95)  # the listed value ranges
    assert -math.pi <= o[17] <= math.pi and -math.pi <= o[18] <= math.pi


def test_car_layouts_keep_start_and_target_clear():
    env = car()
    yaw, target, obst = (np.asarray(x) for x in jax.jit(jax.vmap(env.layout))(jax.random.split(jax.random.PRNGKey(4),
                                                                                               256)))
    assert np.all(np.abs(target) <= 0.9) and np.all(np.linalg.norm(target, axis=-1) >= 0.5)
    assert obst.shape == (256, 7, 2) and np.all(np.abs(obst) <= 0.95)
    keep = env.robot.config.body_radius_m + env.robot.config.obstacle_radius_m + 0.15
    assert np.linalg.norm(obst, axis=-1).min() >= keep - 1e-6
    assert np.linalg.norm(obst - target[:, None], axis=-1).min() >= keep - 1e-6


def test_car_collision_level_and_the_critical_collision_termination():
    env, step = car(), car_step()
    far = jnp.full((7, 2), 0.9).at[:, 1].set(jnp.linspace(-0.9, 0.9, 7))  # out of the way, along x = 0.9
    obst = far.at[0].set(jnp.array([0.35, 0.0]))  # one obstacle straight ahead of the car (heading 0)
    s = car_reset_to()(jnp.float32(0.0), jnp.array([-0.6, 0.6]), obst)
    assert float(s.obs[0]) == 0.0
    levels, seen = [], set()
    for _ in range(60):
        prev = s
        s = step(s, jnp.ones(2))
        x = float(s.pipeline_state.data.qpos[0])
        p = (env.robot.config.body_radius_m + env.robot.config.obstacle_radius_m) - math.hypot(0.35 - x, float(
            s.pipeline_state.data.qpos[1]))  # the overlap depth from the geometry
        want = 0.0 if p <= 0 else 1.0 if p <= 0.02 else 2.0 if p <= 0.05 else 3.0
        assert float(s.obs[0]) == want == float(s.info["collision_level"]), (x, p)
        levels.append(want)
        seen.add(want)
        if float(s.done):
            break
        assert float(s.reward) == pytest.approx(-0.5 * want + (0.05 * (2.7 - float(s.info["distance"]))
                                                if s.info["distance"] <= prev.info["distance"] else -0.04), abs=1e-6)
    assert seen == {0.0, 1.0, 2.0, 3.0}, levels  # the car passes through every level, in order
    assert levels == sorted(levels)
    assert float(s.done) == 1.0 and float(s.info["critical"]) == 1.0 and float(s.info["truncation"]) == 0.0
    assert float(s.reward) == -50.0
    assert float(s.info["collisions"]) == sum(v > 0 for v in levels)


def test_car_leaving_the_arena_ends_the_episode():
    step = car_step()
    far = jnp.full((7, 2), -0.9)
    for axis, sign, yaw in ((0, 1.0, 0.0), (0, -1.0, math.pi), (1, 1.0, math.pi / 2), (1, -1.0, -math.pi / 2)):
        s = car_reset_to()(jnp.float32(yaw), jnp.array([0.0, 0.5]), far.at[:, 1].set(0.9))
        data = s.pipeline_state.data
        s = s.replace(pipeline_state=s.pipeline_state.replace(data=data.replace(
            qpos=data.qpos.at[axis].set(sign * 0.945))))
        s1 = step(s, jnp.zeros(2))  # standing just inside: nothing ends
        assert float(s1.done) == 0.0 and float(s1.info["out_of_bounds"]) == 0.0
        for _ in range(5):  # 11 mm a step at full speed: across ±0.95 m within one or two
            s = step(s, jnp.ones(2))
            if float(s.done):
                break
        pos = float(s.pipeline_state.data.qpos[axis])
        assert float(s.done) == 1.0 and float(s.info["out_of_bounds"]) == 1.0, (axis, sign, pos)
        assert sign * pos > 0.95 and float(s.reward) == -50.0 and float(s.info["truncation"]) == 0.0


def test_car_reaching_does_not_end_the_episode_and_the_step_limit_truncates():
    env, step = car(), car_step()
    far = jnp.full((7, 2), 0.9).at[:, 1].set(jnp.linspace(-0.9, 0.9, 7))
    s = car_reset_to()(jnp.float32(0.0), jnp.array([0.03, 0.0]), far)  # the target 3 cm away: reached
    for _ in range(3):
        s = step(s, jnp.zeros(2))
        assert float(s.info["reached"]) == 1.0 and float(s.reward) == 80.0 and float(s.done) == 0.0
    s = step(s.replace(info={**s.info, "step_count": jnp.int32(env.episode_steps - 1)}), jnp.zeros(2))
    assert float(s.done) == 1.0 and float(s.info["truncation"]) == 1.0 and float(s.reward) == 80.0


def _obstacle_conaffinity(robot):
    xml = robot._build_xml(robot.config)
    return re.findall(r'name="obstacle\d+" type="capsule" size="[^"]*" contype="0" conaffinity="(\d)"', xml)


def test_the_thesis_cars_obstacles_exert_no_contact_force():
    """The thesis car's obstacles are sensed, not felt (how deep the car is in one is its collision level; the
    critical-collision test drives 5 cm into one); the default diffdrive's still collide with the bumper."""
    default = robot_for("diffdrive", n_obstacles=4)
    assert default.config.obstacle_contact and _obstacle_conaffinity(default) == ["2"] * 4
    thesis = car().robot
    assert not thesis.config.obstacle_contact and _obstacle_conaffinity(thesis) == ["0"] * 7


def _previous_diffdrive_reset(robot, model, rng):
    """`mjx_models.diffdrive.DiffDrive.reset_with` as it was before `reset_to` (commit 2cb9712), frozen."""
    c = robot.config
    k_yaw, k_target, k_obst = jax.random.split(rng, 3)
    yaw = jax.random.uniform(k_yaw, (), minval=-jnp.pi, maxval=jnp.pi)
    target = robot._sample_xy(k_target, 1, c.target_min_m)[0]
    data = mjx.make_data(model)
    qpos = data.qpos.at[3].set(jnp.cos(yaw / 2)).at[6].set(jnp.sin(yaw / 2))
    mocap = data.mocap_pos.at[0, :2].set(target)
    if c.n_obstacles:
        clear = c.body_radius_m + c.obstacle_radius_m + 0.15
        obst = robot._sample_xy(k_obst, c.n_obstacles, clear)
        d = obst - target
        dn = jnp.linalg.norm(d, axis=-1, keepdims=True)
        obst = jnp.where(dn < clear, target + d / jnp.maximum(dn, 1e-6) * clear, obst)
        mocap = mocap.at[1:, :2].set(obst).at[1:, 2].set(0.15)
    data = mjx.forward(model, data.replace(qpos=qpos, mocap_pos=mocap))
    _, metrics = robot._reward(data)
    return data, robot._obs(data), metrics


def test_car_nav_shaped_is_the_previous_car():
    shaped = make("car_nav_shaped")
    assert type(shaped).__name__ == "CarNav" and shaped.observation_size == 24 and shaped.reach_m == 0.15
    robot = shaped.robot
    keys = jax.random.split(jax.random.PRNGKey(5), 3)
    new = jax.jit(jax.vmap(lambda k: robot.reset_with(robot.mjx_model, k)))(keys)
    old = jax.jit(jax.vmap(lambda k: _previous_diffdrive_reset(robot, robot.mjx_model, k)))(keys)
    for a, b in ((new.data.qpos, old[0].qpos), (new.data.mocap_pos, old[0].mocap_pos), (new.data.xpos, old[0].xpos),
                 (new.obs, old[1]), (new.metrics["distance"], old[2]["distance"])):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


# ---------------------------------------------------------------- `exolab rl` on the thesis's environments

def test_exolab_rl_names_and_evaluates_both_variants():
    from exolab.rl import DEFAULTS, build_env, config_for, evaluate, evaluate_car

    for name in ("lap_reach", "lap_reach_shaped", "car_nav", "car_nav_shaped"):
        assert config_for(name).env == name
    assert DEFAULTS["lap_reach_shaped"] == DEFAULTS["lap_reach"] and DEFAULTS["car_nav_shaped"] == DEFAULTS["car_nav"]
    log = lambda _: None  # noqa: E731
    assert build_env(config_for("lap_reach"), log)[0].variant == "thesis"
    assert build_env(config_for("lap_reach_shaped"), log)[0].variant == "shaped"
    assert isinstance(build_env(config_for("car_nav"), log)[0], CarNavThesis)
    assert type(build_env(config_for("car_nav_shaped"), log)[0]).__name__ == "CarNav"

    short = LapReach(episode_steps=3, robot=lap().robot)
    ev = evaluate(config_for("lap_reach"), short, lambda obs: jnp.zeros(3), jax.random.PRNGKey(0))
    assert [k for k in ev if k != "success_rate"] == list(THESIS_REGIONS)
    assert all({"successes", "in_target_at_end", "mean_final_distance_mm"} <= set(ev[r]) for r in THESIS_REGIONS)
    assert ev["success_rate"] == sum(ev[r]["successes"] for r in THESIS_REGIONS) / 80

    ev = evaluate_car(CarNavThesis(episode_steps=4, robot=car().robot), lambda obs: jnp.ones(2), jax.random.PRNGKey(0),
                      episodes=3)
    assert ev["episodes"] == 3 and ev["ended_out_of_bounds"] == 0 and ev["ended_critical_collision"] == 0
    assert ev["success_rate"] == 0.0 and ev["collision_steps_per_episode"] == 0.0
