"""myoarm: a reduced MyoSuite/MoBL musculoskeletal right arm with exo3's three degrees of freedom.

Source model: `myoarm_r` of the `myo-sim` package (MyoSuite's models, Apache-2.0), built by its MjSpec
compose pipeline (`myo_sim.load_spec`): the MoBL upper-extremity model (Holzbaur, Murray & Delp 2005,
Ann Biomed Eng 33:829) converted to MuJoCo, 38 DoF and 63 muscles with a passive torso scaffold.

Reduction (done on the MjSpec before compiling, nothing in myo-sim is edited):

- Kept joints: the MoBL shoulder coordinates `elv_angle_r` (plane of elevation) and `shoulder_elv_r`
  (elevation angle), `elbow_flexion_r`, and the joints that MoBL couples to them by linear equality
  constraints: ten shoulder-girdle joints (clavicle and scapula follow the elevation angle, a prescribed
  scapulohumeral rhythm) and `shoulder1_r2_r` (= −plane of elevation, which keeps humeral axial rotation
  independent of the plane). So the model has 14 joint coordinates but 3 independent ones, related
  linearly: qpos = G @ q (G is `MyoArm.G`, shape (14, 3)).
- Deleted joints (MuJoCo then welds each child body to its parent at qpos0 = 0): humeral axial rotation
  `shoulder_rot_r` (exo3 has no such joint), forearm pronation/supination (neutral), the wrist and all
  finger joints. The hand keeps its mass, carried by the forearm.
- Kept muscles: the 15 that cross the glenohumeral joint (DELT1–3, SUPSP, INFSP, SUBSC, TMIN, TMAJ,
  PECM1–3, LAT1–3, CORB), the elbow flexors and extensors (TRIlong/lat/med, ANC, BIClong/short, BRA,
  BRD) and the two forearm muscles with an elbow flexion moment arm above 1.4 cm (ECRL, PT). The wrist
  and finger muscles are deleted (their small elbow moment arms are lost). Muscle parameters, paths,
  wrapping and MuJoCo muscle dynamics are myo-sim's, unchanged.
- Added: `TRAPdesc`, one lumped scapular elevator/upward rotator. MoBL has no scapulothoracic muscles
  (its scapula is driven kinematically by the equality constraints), so the study's trapezius
  descendens channel has no source muscle. The added actuator acts only on the ten girdle joints,
  along the rhythm's direction (a fixed tendon with coefficients G[girdle, elevation] / |.|², so one
  newton of tendon force is one N·m on the elevation coordinate), with MuJoCo's muscle activation
  dynamics and a fixed gain `trap_capacity_nm` (an assumption, not a measured value). Its activation is
  the trapezius channel's source; it takes a share of the elevation torque only through the
  optimisation, not because any data say how much.
- Contacts are disabled (nothing touches; the arm's collision geoms would only cost time).

Coordinates: exo3 uses shoulder flexion f, shoulder abduction a (flexion applied first, then abduction
about the flexed frame), elbow flexion e. With the arm hanging along −z, exo3's humerus direction is
(sin f cos a, sin a, −cos f cos a) in (forward, lateral, up). MoBL's elevation angle is the angle of the
humerus from hanging, its plane of elevation the azimuth from the abduction plane (0) toward flexion
(90°): θ = arccos(cos f cos a), φ = atan2(sin f cos a, sin a). `exo3_to_model` / `model_to_exo3` map
trajectories both ways. Near θ = 0 the plane of elevation is undefined (a coordinate singularity of
MoBL, not of the arm); there φ is interpolated from the nearest well-defined samples, default 90°.
Adduction past the body's midline (a < 0 with f ≈ 0) would need φ ≈ 180°, outside MoBL's range
[−95°, 130°]: such poses are clipped.

Native MuJoCo only (an `mujoco.MjModel`, not MJX): the model has 67 spatial tendons with wrapping and 11
equality constraints, and static optimisation runs per step on the CPU anyway.
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np

SHOULDER_MUSCLES = ("DELT1", "DELT2", "DELT3", "SUPSP", "INFSP", "SUBSC", "TMIN", "TMAJ", "PECM1", "PECM2",
                    "PECM3", "LAT1", "LAT2", "LAT3", "CORB")
ELBOW_MUSCLES = ("TRIlong", "TRIlat", "TRImed", "ANC", "BIClong", "BICshort", "BRA", "BRD", "ECRL", "PT")
TRAPEZIUS = "TRAPdesc"
INDEPENDENT = ("elv_angle_r", "shoulder_elv_r", "elbow_flexion_r")
# what each of the study's 9 electrodes (tasks/myo.py MUSCLES order) records: model muscles, pooled
# with weights proportional to their maximal isometric force (a proxy for the volume under the electrode)
ELECTRODES = (
    ("biceps_brachii", ("BIClong", "BICshort")),
    ("deltoideus_medius", ("DELT2",)),
    ("deltoideus_anterior", ("DELT1",)),
    ("brachialis", ("BRA",)),
    ("brachioradialis", ("BRD",)),
    ("pectoralis_major_clavicular", ("PECM1",)),  # MoBL's PECM1 is the clavicular head
    ("triceps_brachii", ("TRIlong", "TRIlat")),  # the heads under a posterior upper-arm electrode
    ("deltoideus_posterior", ("DELT3",)),
    ("trapezius_descendens", (TRAPEZIUS,)),  # the lumped scapular elevator added here (see above)
)


@dataclasses.dataclass(frozen=True)
class MyoArmConfig:
    muscles: tuple[str, ...] = SHOULDER_MUSCLES + ELBOW_MUSCLES
    trap_capacity_nm: float = 15.0  # assumed strength of the lumped scapular elevator (N·m on elevation)
    timestep: float = 0.002  # myo-sim's own; also exo3's encoder period
    disable_contact: bool = True


def default_config() -> MyoArmConfig:
    return MyoArmConfig()


def exo3_to_model(q_exo: np.ndarray, min_elevation_deg: float = 5.0) -> np.ndarray:
    """exo3 angles (T, 3) rad (shoulder flexion, shoulder abduction, elbow) → MoBL (plane, elevation, elbow)."""
    q_exo = np.atleast_2d(np.asarray(q_exo, np.float64))
    f, a, e = q_exo[:, 0], q_exo[:, 1], q_exo[:, 2]
    fwd, lat = np.sin(f) * np.cos(a), np.sin(a)
    elev = np.arccos(np.clip(np.cos(f) * np.cos(a), -1.0, 1.0))
    plane = np.arctan2(fwd, lat)
    ok = elev >= np.deg2rad(min_elevation_deg)
    if ok.any():
        plane = np.interp(np.arange(len(plane)), np.flatnonzero(ok), np.unwrap(plane[ok]))
    else:
        plane = np.full_like(plane, np.pi / 2)
    plane = np.clip(plane, np.deg2rad(-95.0), np.deg2rad(130.0))
    return np.stack([plane, elev, e], axis=1)


def model_to_exo3(q_model: np.ndarray) -> np.ndarray:
    """MoBL (plane, elevation, elbow) (T, 3) rad → exo3 (shoulder flexion, shoulder abduction, elbow)."""
    q_model = np.atleast_2d(np.asarray(q_model, np.float64))
    p, t, e = q_model[:, 0], q_model[:, 1], q_model[:, 2]
    fwd, lat, down = np.sin(t) * np.sin(p), np.sin(t) * np.cos(p), np.cos(t)
    a = np.arcsin(np.clip(lat, -1.0, 1.0))
    f = np.arctan2(fwd, down)
    return np.stack([f, a, e], axis=1)


class MyoArm:
    """The reduced arm, built and compiled once. `mj_model` is a native `mujoco.MjModel`."""

    name = "myoarm"

    def __init__(self, config: MyoArmConfig | None = None):
        import mujoco

        try:
            import myo_sim
        except ImportError as err:  # pragma: no cover - exercised only without the dependency
            raise ImportError("mjx_models.myoarm needs the myo-sim package (pip install myo-sim==0.2.3)") from err
        self.config = c = config or default_config()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # myo-sim's "attaching a spec with an empty prefix"
            spec = myo_sim.load_spec("myoarm_r")
        coupled = {e.name1 for e in spec.equalities}  # the joints MoBL ties to the shoulder coordinates
        keep_joints = coupled | set(INDEPENDENT)
        for j in list(spec.joints):
            if j.name not in keep_joints:
                spec.delete(j)
        keep_muscles = set(c.muscles)
        for a in list(spec.actuators):
            if a.name not in keep_muscles:
                spec.delete(a)
        used = {a.target for a in spec.actuators}
        for t in list(spec.tendons):
            if t.name not in used:
                spec.delete(t)
        if c.disable_contact:
            spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
        spec.option.timestep = c.timestep
        girdle = {e.name1: (e.name2, float(e.data[1])) for e in spec.equalities}
        elev = [(j, coef) for j, (k, coef) in girdle.items() if k == "shoulder_elv_r"]
        norm2 = sum(coef**2 for _, coef in elev)
        tendon = spec.add_tendon(name=TRAPEZIUS + "_tendon")
        for j, coef in elev:
            tendon.wrap_joint(j, coef / norm2)
        act = spec.add_actuator(name=TRAPEZIUS, target=tendon.name)
        act.trntype = mujoco.mjtTrn.mjTRN_TENDON
        act.dyntype = mujoco.mjtDyn.mjDYN_MUSCLE
        ref = next(a for a in spec.actuators if a.name == "DELT1")
        act.dynprm = ref.dynprm
        act.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        act.gainprm[0] = c.trap_capacity_nm
        act.biastype = mujoco.mjtBias.mjBIAS_NONE
        act.ctrllimited = 1
        act.ctrlrange = [0.0, 1.0]
        self.spec = spec
        self.mj_model = m = spec.compile()
        self.muscles = tuple(m.actuator(i).name for i in range(m.nu))
        self.joints = tuple(m.joint(i).name for i in range(m.njnt))
        # qpos = G @ q for the 3 independent coordinates (every kept joint is a hinge: nq == nv)
        ind = [m.joint(n).id for n in INDEPENDENT]
        G = np.zeros((m.nv, 3))
        for k, jid in enumerate(ind):
            G[m.jnt_dofadr[jid], k] = 1.0
        for e in range(m.neq):
            j1, j2 = m.eq_obj1id[e], m.eq_obj2id[e]
            if m.eq_data[e][0] != 0.0 or np.any(m.eq_data[e][2:5] != 0.0):
                raise ValueError(f"equality {m.eq(e).name} is not a linear coupling q1 = c·q2")
            G[m.jnt_dofadr[j1], ind.index(j2)] = m.eq_data[e][1]
        self.G = G
        self.independent_dofs = np.array([m.jnt_dofadr[j] for j in ind])
        self.q_range = np.array([m.jnt_range[j] for j in ind])
        self._channel_weights = self._electrode_weights()

    def _electrode_weights(self) -> np.ndarray:
        """(n_muscles, 9) pooling of model muscles into the study's electrode channels (columns sum to 1)."""
        m = self.mj_model
        W = np.zeros((m.nu, len(ELECTRODES)))
        for k, (_, names) in enumerate(ELECTRODES):
            for n in names:
                i = self.muscles.index(n)
                W[i, k] = m.actuator_gainprm[i, 2] if m.actuator_gaintype[i] == 2 else 1.0
            W[:, k] /= W[:, k].sum()
        return W

    @property
    def channel_names(self) -> tuple[str, ...]:
        return tuple(n for n, _ in ELECTRODES)

    def channels(self, per_muscle: np.ndarray) -> np.ndarray:
        """Per-muscle signals (..., n_muscles) → the 9 electrode channels (..., 9)."""
        return per_muscle @ self._channel_weights

    def qpos(self, q: np.ndarray) -> np.ndarray:
        """Independent coordinates (..., 3) → all joint positions (..., nq)."""
        return np.asarray(q) @ self.G.T

    def make_data(self, q: np.ndarray | None = None, qd: np.ndarray | None = None):
        import mujoco

        d = mujoco.MjData(self.mj_model)
        if q is not None:
            d.qpos[:] = self.qpos(q)
        if qd is not None:
            d.qvel[:] = self.qpos(qd)
        mujoco.mj_forward(self.mj_model, d)
        return d
