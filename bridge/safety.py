"""Safety layer between the controller and the exoskeleton's pressure regulators (numpy only).

`clamp(cmd, q_deg, qd_dps, limits)` returns the pressure command (3,) psi that may actually be sent, and the
reason when it differs from a plain clip:
- any non-finite command, joint angle or velocity → zero pressure on every line (the safe state);
- each line clipped to ±`max_pressure_psi`;
- a joint within `margin_deg` of its range (exo3's: shoulder flexion −20…170°, abduction −10…150°, elbow
  0…145°) gets no pressure that pushes it further out (positive pressure drives the joint positive);
- a joint moving faster than `max_velocity_dps` gets no pressure in the direction it is moving.
`Watchdog` tracks when each link (encoders, EMG, decoder) last delivered; `expired(now)` names the silent ones,
and the loop commands zero pressure while any is. Both refuse settings that would disable them (NaN, inf, a
margin that covers a whole joint range, a pressure limit beyond `PRESSURE_CEILING_PSI`) with a ValueError.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

PRESSURE_CEILING_PSI = 100.0  # no setting may allow more: beyond the regulators' range, and far beyond float32's
JOINT_RANGE_DEG = 360.0  # a joint limit beyond ±this is not an angle of the exoskeleton
VELOCITY_CEILING_DPS = 1000.0  # a velocity limit above this limits nothing a wearer's arm does


@dataclasses.dataclass(frozen=True)
class Limits:
    max_pressure_psi: float = 40.0
    joint_lo_deg: tuple = (-20.0, -10.0, 0.0)
    joint_hi_deg: tuple = (170.0, 150.0, 145.0)
    margin_deg: float = 5.0
    max_velocity_dps: float = 180.0

    def __post_init__(self):
        if not 0 < self.max_pressure_psi <= PRESSURE_CEILING_PSI:
            raise ValueError(f"max_pressure_psi must be in (0, {PRESSURE_CEILING_PSI:g}] psi, "
                             f"got {self.max_pressure_psi}")
        if not 0 < self.max_velocity_dps <= VELOCITY_CEILING_DPS:
            raise ValueError(f"max_velocity_dps must be in (0, {VELOCITY_CEILING_DPS:g}] deg/s, "
                             f"got {self.max_velocity_dps}")
        lo, hi = np.asarray(self.joint_lo_deg, float), np.asarray(self.joint_hi_deg, float)
        if lo.shape != (3,) or hi.shape != (3,):
            raise ValueError(f"joint_lo_deg and joint_hi_deg need 3 angles each, got {self.joint_lo_deg} / "
                             f"{self.joint_hi_deg}")
        if not (np.all(np.abs(lo) <= JOINT_RANGE_DEG) and np.all(np.abs(hi) <= JOINT_RANGE_DEG) and np.all(lo < hi)):
            raise ValueError(f"every joint needs finite limits lo < hi within ±{JOINT_RANGE_DEG:g}°, got "
                             f"{self.joint_lo_deg} / {self.joint_hi_deg}")
        if not 0 <= self.margin_deg < np.min(hi - lo) / 2:
            raise ValueError(f"margin_deg must be ≥ 0 and less than half the narrowest joint range "
                             f"({np.min(hi - lo) / 2:g}°), got {self.margin_deg}")


SAFE = np.zeros(3)


def clamp(cmd, q_deg, qd_dps, limits: Limits = Limits()) -> tuple[np.ndarray, str | None]:
    """→ (command (3,) psi within ±max_pressure_psi, reason or None)."""
    cmd, q, qd = (np.asarray(a, np.float64).reshape(-1) for a in (cmd, q_deg, qd_dps))
    if not (cmd.shape == q.shape == qd.shape == (len(limits.joint_lo_deg),)):
        return SAFE.copy(), f"wrong sizes: command {cmd.shape}, angles {q.shape}, velocities {qd.shape}"
    if not (np.isfinite(cmd).all() and np.isfinite(q).all() and np.isfinite(qd).all()):
        return SAFE.copy(), "non-finite command or sensor value"
    out = np.clip(cmd, -limits.max_pressure_psi, limits.max_pressure_psi)
    reason = "clipped to the pressure range" if np.any(out != cmd) else None
    lo = np.asarray(limits.joint_lo_deg) + limits.margin_deg
    hi = np.asarray(limits.joint_hi_deg) - limits.margin_deg
    outward = ((q >= hi) & (out > 0)) | ((q <= lo) & (out < 0))
    fast = (np.abs(qd) > limits.max_velocity_dps) & (np.sign(out) == np.sign(qd))
    if outward.any() or fast.any():
        out = np.where(outward | fast, 0.0, out)
        reason = "joint limit" if outward.any() else "velocity limit"
    return out, reason


class Watchdog:
    """timeouts: link name → seconds it may stay silent."""

    def __init__(self, timeouts: dict[str, float], now: float):
        bad = {k: v for k, v in dict(timeouts).items() if not 0 < v < math.inf}
        if bad:
            raise ValueError(f"watchdog timeouts must be positive and finite seconds, got {bad}")
        self.timeouts = dict(timeouts)
        self.last = {name: now for name in timeouts}

    def kick(self, name: str, now: float) -> None:
        if name not in self.last:
            raise KeyError(f"unknown link {name!r}; the watchdog knows {sorted(self.last)}")
        self.last[name] = now

    def expired(self, now: float) -> list[str]:
        return [n for n, t in self.last.items() if now - t > self.timeouts[n]]
