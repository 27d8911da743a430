"""Laparoscope reaching (the thesis, §3.2.1): steer the tip to a random target inside the workspace.

Observation (9,): target xyz (m), tip xyz (m), joint target velocities (3,) (the `laparoscope` model's).
Action (3,) in [-1, 1] → joint target velocities × `max_velocity` (roll, pitch rad/s; insertion m/s).
At most `episode_steps` (1400, Table V's "maximum interactions per trajectory") steps; each episode a new target
(the tip position of a random joint configuration) and the tip back at its initial position.

Two variants (`variant`):

- "thesis" (the default): eq. 3.1.2 as written, `thesis_reward` — 200 when d_t ≤ `reach_m` (0.015 m), else
  0.05 + 0.1·e^(−d_t) when d_t ≤ d_{t−1} and −0.05 when d_t > d_{t−1} — and "no early termination state": only
  the step limit ends an episode (a time-limit truncation), reaching included. Evaluation regions
  (`THESIS_REGIONS`): the four roll/pitch quadrants × two insertion-depth bands (shallow: the lower half of the
  insertion range, deep: the upper half), so success at large insertion depth is measured on its own.
- "shaped" (`lap_reach_shaped`; the recorded S4 results): the behaviour before the thesis variant, unchanged —
  +0.05 + 0.1·e^(−d) when strictly closer, −0.05 otherwise, +200 *added* and the episode *ends* when d < 0.015 m;
  regions `REGIONS`, the four roll/pitch quadrants with the insertion drawn over its whole range.

In both the simulator's divergence guard (`Laparoscope.done_if_diverged`, NaN/overflow) still ends an episode;
it is no task condition and does not fire on a healthy simulation. `info["reached"]` is 1 on every step the tip
is within `reach_m` (≤ for "thesis", < for "shaped").
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mjx_models.laparoscope import Laparoscope
from tasks.rl.base import Env, State, count_step, episode_info

VARIANTS = ("thesis", "shaped")
REGIONS = ("roll- pitch-", "roll- pitch+", "roll+ pitch-", "roll+ pitch+")  # the shaped variant's
DEPTHS = ("shallow", "deep")  # lower / upper half of the insertion range
THESIS_REGIONS = tuple(f"{q} {d}" for q in REGIONS for d in DEPTHS)  # index 2 * quadrant + depth band


def thesis_reward(d: jax.Array, d_prev: jax.Array, reach_m: float = 0.015) -> jax.Array:
    """Eq. 3.1.2: 200 if d ≤ reach_m, else 0.05 + 0.1·e^(−d) if d ≤ d_prev, else −0.05 (d in m).

    The cases overlap where the tip is inside the target; the reaching case is read as taking precedence (the
    equation lists it last, as the exception, and gives no sum)."""
    moving = jnp.where(d <= d_prev, 0.05 + 0.1 * jnp.exp(-d), -0.05)
    return jnp.where(d <= reach_m, 200.0, moving).astype(jnp.float32)


class LapReach(Env):
    discrete = False

    def __init__(self, episode_steps: int = 1400, reach_m: float = 0.015, robot: Laparoscope | None = None,
                 variant: str = "thesis"):
        if variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}")
        self.robot = robot or Laparoscope()
        self.episode_steps, self.reach_m, self.variant = episode_steps, reach_m, variant
        self.regions = THESIS_REGIONS if variant == "thesis" else REGIONS
        self.vmax = jnp.asarray(self.robot.config.max_velocity, jnp.float32)
        lo_hi = jnp.asarray(self.robot.config.target_range, jnp.float32)
        self._lo, self._hi = lo_hi[:, 0], lo_hi[:, 1]

    def _start(self, q_target: jax.Array) -> State:
        rs = self.robot.reset_to(self.robot.mjx_model, q_target)
        d = jnp.linalg.norm(rs.obs[:3] - rs.obs[3:6])
        zero = jnp.zeros((), jnp.float32)
        info = {**episode_info(), "distance": d, "reached": zero}
        return State(rs, rs.obs, zero, zero, {"distance": d}, info)

    def reset(self, rng: jax.Array) -> State:
        return self._start(jax.random.uniform(rng, (3,), minval=self._lo, maxval=self._hi))

    def reset_in_region(self, rng: jax.Array, region: int) -> State:
        """A target in region `region` of `self.regions`.

        Quadrant q (bit 1: roll sign, bit 0: pitch sign) with |roll|, |pitch| at least 10 % of their range; the
        shaped variant draws the insertion over its whole range (region = q), the thesis variant over the lower
        (shallow) or upper (deep) half (region = 2 q + band)."""
        u = jax.random.uniform(rng, (3,))
        if self.variant == "thesis":
            quadrant, band = region // 2, region % 2
            mid = 0.5 * (self._lo[2] + self._hi[2])
            lo = jnp.where(band == 1, mid, self._lo[2])
            hi = jnp.where(band == 1, self._hi[2], mid)
        else:
            quadrant, lo, hi = region, self._lo[2], self._hi[2]
        signs = jnp.stack([jnp.where(quadrant // 2 == 1, 1.0, -1.0), jnp.where(quadrant % 2 == 1, 1.0, -1.0)])
        rp = signs * (0.1 + 0.9 * u[:2]) * self._hi[:2]  # |angle| at least 10 % of the range: inside the quadrant
        ins = lo + u[2] * (hi - lo)
        return self._start(jnp.concatenate([rp, ins[None]]))

    def step(self, state: State, action: jax.Array) -> State:
        rs = self.robot.step(state.pipeline_state, jnp.clip(action, -1.0, 1.0) * self.vmax)
        d = jnp.linalg.norm(rs.obs[:3] - rs.obs[3:6])
        if self.variant == "thesis":
            reached = d <= self.reach_m
            reward = thesis_reward(d, state.info["distance"], self.reach_m)
            terminated = rs.done > 0  # a diverged simulation only: the thesis has no early termination
        else:
            closer = d < state.info["distance"]
            reached = d < self.reach_m
            reward = jnp.where(closer, 0.05 + 0.1 * jnp.exp(-d), -0.05) + 200.0 * reached
            terminated = reached | (rs.done > 0)
        info, done = count_step({**state.info, "distance": d, "reached": reached.astype(jnp.float32)},
                                terminated, self.episode_steps)
        return State(rs, rs.obs, reward.astype(jnp.float32), done, {**state.metrics, "distance": d}, info)

    @property
    def observation_size(self) -> int:
        return 9

    @property
    def action_size(self) -> int:
        return 3

    @property
    def backend(self) -> str:
        return "mjx"
