"""Arm segment parameters from standard anthropometric tables (Winter, 2009).

Segment mass = fraction · body mass; segment length = fraction · height;
centre of mass at a fraction of the length from the proximal joint; radius of
gyration about the centre of mass as a fraction of the length. Works on floats
or arrays (numpy or jax), so the same numbers build the nominal MJCF and the
batched per-user `mjx.Model`.
"""

from __future__ import annotations

# segment: (mass fraction, length fraction of height, COM fraction from proximal, r_gyr fraction)
WINTER_ARM = {
    "upper_arm": (0.028, 0.186, 0.436, 0.322),
    "forearm": (0.016, 0.146, 0.430, 0.303),
    "hand": (0.006, 0.108, 0.506, 0.297),
}
LONG_AXIS_FRACTION = 0.1  # radius of gyration about the long axis, as a fraction of length


def arm_segments(height_m, mass_kg) -> dict[str, dict]:
    """Per segment: mass (kg), length (m), com (m from proximal joint), inertia (3,) kg·m².

    Inertia is the diagonal about the centre of mass in the segment frame whose
    z axis runs along the segment: (I_transverse, I_transverse, I_long).
    """
    out = {}
    for seg, (fm, fl, fc, fr) in WINTER_ARM.items():
        m = fm * mass_kg
        length = fl * height_m
        it = m * (fr * length) ** 2
        il = m * (LONG_AXIS_FRACTION * length) ** 2
        out[seg] = {"mass": m, "length": length, "com": fc * length, "inertia": (it, it, il)}
    return out
