"""Why the biceps does not lead elbow flexion on the musculoskeletal population (tasks/musculo.py).

On `myo.small_config()` with `emg_source="musculo"` (8 users, one repetition each), for every user's unloaded elbow
flexion:

1. the onset test of `tests/test_myo.py` (biceps envelope, 10 Hz zero-phase, at 20 % of its rise; motion at a 2°
   excursion) and its lead against the user's electromechanical delay;
2. the electrode channels' excitation (biceps, brachialis, brachioradialis, triceps, posterior deltoid) at rest and
   at their largest during the first flexion, from the excitations static optimisation computes for the movement
   exo3 recorded (captured from `make_dataset`'s call of `musculo.population_emg`);
3. for user 0's arm, the joint torques static optimisation must supply at rest in a few postures, split into
   gravity and the muscles' passive force (what makes the flexion start with the extensors letting go);
4. at the start posture, each large muscle's normalised fibre length and passive force as a fraction of its
   maximal isometric force: MuJoCo's curve with myo-sim's parameters, beside the passive force-length curve of
   OpenSim's Thelen (2003) muscle that MoBL was built with (strain 0.6 at F0, shape 4);
5. the three elbow flexors' EMG channels (biceps, brachialis, brachioradialis), each with the test's detector
   (`tasks.signals.emg_onset_and_rise`): onset, envelope rise, and the lead of the first to rise and of the one
   that rises most.

The passive curve static optimisation counts on is `MyoConfig.passive_curve` (default Thelen's; `--passive mujoco`
for MuJoCo's with myo-sim's parameters, the curve the population used before).

    python benchmarks/musculo_onsets.py [--passive thelen|mujoco]       # about 1 min on 2 cores
"""

from __future__ import annotations

import argparse
import dataclasses

import jax
import mujoco
import numpy as np

from tasks import musculo, myo
from tasks import signals as S

CHANNELS = ("biceps_brachii", "brachialis", "brachioradialis", "triceps_brachii", "deltoideus_posterior")
FLEXORS = ("biceps_brachii", "brachialis", "brachioradialis")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--passive", choices=myo.PASSIVE_CURVES, default="thelen")
    passive = ap.parse_args().passive
    cfg = dataclasses.replace(myo.small_config(), n_reps=1, emg_source="musculo", passive_curve=passive)
    captured = {}
    generate = musculo.population_emg

    def capture(users, traits, jobs, dt, cfg, workers=None):
        captured.update(users=users, traits=traits, jobs=jobs, dt=dt)
        return generate(users, traits, jobs, dt, cfg, workers)

    musculo.population_emg = capture
    try:
        ds = myo.make_dataset(cfg, jax.random.PRNGKey(0), keep_raw=True)
    finally:
        musculo.population_emg = generate
    users, traits, jobs, dt = (captured[k] for k in ("users", "traits", "jobs", "dt"))
    arm = musculo.shared_arm()
    col = [arm.channel_names.index(n) for n in CHANNELS]
    print(f"elbow flexion, unloaded, one repetition per user (myo.small_config(), emg_source='musculo', "
          f"passive_curve={passive!r})\n")
    print("user  EMD ms  2° motion s  biceps onset s  lead ms  test's band ms | excitation rest → peak of the "
          "first flexion: " + ", ".join(CHANNELS))
    agonists = []
    for u in range(cfg.n_users):
        task = u * len(myo.MOVEMENTS)  # movement 0: elbow flexion, no load
        r, job = ds.raw[task][0], jobs[task]
        move_on = S.motion_onset(r["encoders"][:, 2])
        emg_on = S.emg_onset(r["emg"][:, 0], move_on)
        emd = traits[u]["emd"]
        flexors = {n: S.emg_onset_and_rise(r["emg"][:, arm.channel_names.index(n)], move_on) for n in FLEXORS}
        agonists.append((u, emd, move_on, flexors))
        um = musculo.user_muscles(users[u], traits[u])
        inputs, _ = musculo.excitations(arm, musculo.user_model(arm, um, job["load_kg"]), job["q"], dt, um,
                                        cfg.assistance, cfg.so_hz, passive=passive)
        ch = arm.channels(inputs)[:, col]
        t = np.arange(len(ch)) * dt
        rest, first = ch[(t > 0.15) & (t < 0.25)].mean(0), ch[(t > 0.15) & (t < move_on + 0.5)].max(0)
        cells = ", ".join(f"{a:.3f} → {b:.3f}" for a, b in zip(rest, first, strict=True))
        print(f"{u:4d}  {1e3 * emd:6.0f}  {move_on:11.3f}  {emg_on:14.3f}  {1e3 * (move_on - emg_on):7.0f}  "
              f"{1e3 * (emd - 0.01):.0f} to {1e3 * (emd + 0.15):.0f} | {cells}")
    print("\nthe elbow flexors' EMG channels, each by the same detector: onset s (envelope rise above rest); the "
          "agonist's lead by two definitions, both looked at after the biceps alone lagged in one user (so neither "
          "is the tested criterion): the first flexor channel to rise, and the channel whose envelope rises most\n")
    print("user  EMD ms  2° motion s  " + "  ".join(f"{n:>24s}" for n in FLEXORS) + "  first: lead ms, in band  "
          "largest rise: lead ms, in band")
    for u, emd, move_on, flexors in agonists:
        cells = "  ".join(f"{on:8.3f} ({rise:.4f}){'':7s}" for on, rise in flexors.values())
        ends = []
        for pick in (min(flexors, key=lambda n: flexors[n][0]), max(flexors, key=lambda n: flexors[n][1])):
            lead = move_on - flexors[pick][0]
            ends.append(f"{pick} {1e3 * lead:.0f}, {'yes' if emd - 0.01 < lead < emd + 0.15 else 'no'}")
        print(f"{u:4d}  {1e3 * emd:6.0f}  {move_on:11.3f}  {cells}  {ends[0]:24s}  {ends[1]}")

    um = musculo.user_muscles(users[0], traits[0])
    m = musculo.user_model(arm, um, 0.0)
    d = mujoco.MjData(m)
    print("\nuser 0's arm at rest (model coordinates: elevation plane 90°, elevation, elbow), N·m the muscles must "
          f"supply without the exoskeleton = gravity − the muscles' passive torque ({passive}'s curve)\n")
    print("elevation°  elbow°  needed (plane, elevation, elbow)   gravity               muscles' passive torque")
    z = np.zeros(3)

    def vec(x):
        return np.array2string(np.round(x, 2) + 0.0, precision=2, suppress_small=True)

    for elv in (0, 20, 40):
        for elb in (10, 45, 90):
            q = np.deg2rad([90.0, elv, elb])
            _, b = musculo._so_terms(arm, m, d, q, z, z, 0.0, passive)
            _, b1 = musculo._so_terms(arm, m, d, q, z, z, 1.0, passive)
            grav = b - b1
            print(f"{elv:10d}  {elb:6d}  {vec(b):32s}  {vec(grav):20s}  {vec(grav - b)}")
    A, _ = musculo._so_terms(arm, m, d, np.deg2rad([90.0, 0.0, 10.0]), z, z, 0.0)
    print("\nat rest (elevation 0°, elbow 10°): normalised fibre length L, passive force / F0 by MuJoCo's curve "
          "(myo-sim's parameters) and by Thelen 2003's (exp(4 (L − 1) / 0.6) − 1) / (exp(4) − 1)")
    d.act[:] = 0.0
    mujoco.mj_fwdActuation(m, d)
    muscles, lengths = musculo.muscle_ids(m), musculo.fibre_length(m, d)
    for name in ("DELT1", "DELT2", "SUPSP", "BIClong", "BRA", "BRD", "TRIlong", "TRIlat"):
        i = m.actuator(name).id
        L = lengths[list(muscles).index(i)]
        thelen = float(musculo.thelen_passive(L))
        print(f"  {name:8s} L {L:.3f}  MuJoCo {-d.actuator_force[i] / m.actuator_gainprm[i, 2]:.3f}  "
              f"Thelen {thelen:.3f}")
    print("\nN·m per unit activation at rest (elevation 0°, elbow 10°), (plane, elevation, elbow):")
    for name in ("BIClong", "BICshort", "BRA", "BRD", "TRIlong", "TRIlat", "DELT3"):
        print(f"  {name:9s} {vec(A[:, arm.muscles.index(name)])}")


if __name__ == "__main__":
    main()
