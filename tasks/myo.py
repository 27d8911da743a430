"""The 112-task myoelectric dataset simulated on exo3: 8 users × 14 movements × 5 repetitions.

Per repetition: the user's arm (Winter segments for their height and mass,
0 or 1 kg in the hand) performs `cycles` minimum-jerk reaches and returns at
the user's own pace and joint order, each cycle with its own amplitude, pace
and pause (so a movement's onset is not predictable from the clock), assisted by exo3's PD + gravity compensation at
`assistance` strength; the wearer's muscles supply the rest (a human PD +
gravity feed-forward, applied as joint torque in MJX). The recorded human
torque — by construction the arm's inverse dynamics minus the exoskeleton's
torque and passive forces — is split over 9 muscles by signed moment arms,
scaled by user-specific gains, delayed backwards by the electromechanical
delay (EMG precedes motion), and turned into raw EMG at 1925.125 Hz:
activation-modulated band-limited noise, with fatigue (amplitude up, spectrum
down) growing through each session, crosstalk between neighbouring
electrodes, electrode shifts of up to 10 mm between the 4 sessions, 50 Hz
mains interference and sensor noise. That is `emg_source="torque"`. By default (`emg_source="musculo"`) the EMG
comes instead from the muscle excitations that make each user's MyoSuite/MoBL arm perform the movement recorded on
exo3 (`tasks.musculo`: per-user masses, strength, activation dynamics and delay; static optimisation; the same
electrode model).
Gyroscopes come from MJX's gyro sensors
(±250 dps) resampled to 148.148 Hz; encoders at 500 Hz, quantised to the study's HEDM-5500
(4096 counts per revolution).

`make_dataset(config, key)` returns a `MyoDataset`: the fused TaskSet of the causal
pipeline (`signals.StreamingFeatures`; signals N × 21: 9 EMG envelopes, 9 gyro channels, 3 encoders at the
EMG rate; targets: the 3 encoder angles) plus per-task metadata and, on
request, the raw streams. Deterministic from the key.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import scipy.signal

from mjx_models import exo3
from tasks import signals as S
from tasks.taskset import TaskSet, from_streams

MUSCLES = (
    "biceps_brachii", "deltoideus_medius", "deltoideus_anterior", "brachialis", "brachioradialis",
    "pectoralis_major_clavicular", "triceps_brachii", "deltoideus_posterior", "trapezius_descendens",
)
# signed moment arms (m) of each muscle about (shoulder flexion, shoulder abduction, elbow flexion)
MOMENT_ARMS = np.array([
    [0.010, 0.000, 0.035],    # biceps brachii
    [0.000, 0.030, 0.000],    # deltoideus medius
    [0.030, 0.010, 0.000],    # deltoideus anterior
    [0.000, 0.000, 0.025],    # brachialis
    [0.000, 0.000, 0.040],    # brachioradialis
    [0.025, -0.010, 0.000],   # pectoralis major, clavicular head
    [-0.010, 0.000, -0.030],  # triceps brachii
    [-0.030, 0.005, 0.000],   # deltoideus posterior
    [0.000, 0.020, 0.000],    # trapezius descendens
]).T  # (3, 9)
ENCODER_CHANNELS = (18, 19, 20)  # the fused input's joint-angle columns (after 9 EMG and 9 gyro channels)
JOINT_SETS = ((2,), (0,), (1,), (0, 1), (0, 2), (1, 2), (0, 1, 2))  # E, SF, SA, the three pairs, all three
MOVEMENTS = tuple(
    ("+".join(exo3.JOINTS[j] for j in js) + (" 1kg" if load else ""), js, load)
    for load in (0.0, 1.0) for js in JOINT_SETS
)
AMPLITUDE_DEG = np.array([70.0, 60.0, 90.0])  # reach amplitude per joint
MAX_TORQUE_NM = np.array([30.0, 30.0, 15.0])  # joint torque at which a muscle is fully active
EMG_SOURCES = ("torque", "musculo")
PASSIVE_CURVES = ("thelen", "mujoco")


@dataclasses.dataclass(frozen=True)
class MyoConfig:
    n_users: int = 8
    n_reps: int = 5
    n_sessions: int = 4
    move_s: tuple[float, float] = (0.9, 1.6)  # range of users' movement duration (pace)
    rest_s: float = 0.4  # at rest before the first and after the last cycle of a repetition
    hold_s: float = 0.4
    cycles: int = 3  # reach-and-return cycles per repetition (≈13 s; study_config's 5: ≈21 s, the study's shot)
    pause_s: tuple[float, float] = (0.5, 2.0)  # rest between cycles, drawn per cycle
    cycle_scale: tuple[float, float] = (0.8, 1.05)  # each cycle's amplitude, a fraction of the user's reach
    assistance: float = 0.5  # fraction of the PD + gravity law the exoskeleton supplies
    max_shift_mm: float = 10.0
    emd_s: tuple[float, float] = (0.04, 0.09)  # electromechanical delay range
    cocontraction: tuple[float, float] = (0.02, 0.12)  # range of users' resting co-contraction (musculo: half of it is
    # every muscle's smallest activation)
    gain_spread: float = 0.7  # log-normal spread of users' muscle gains
    mains_mv: float = 0.01
    noise_mv: float = 0.01
    encoder_cpr: int = 4096  # HEDM-5500 B12: 1024 cycles/rev, quadrature-decoded ×4 → 0.088° steps
    envelope_hz: float = 5.0  # the study's EMG envelope low-pass (causal, 4th order: ~85 ms delay)
    envelope_order: int = 4
    window: int = 481  # 250 ms at 1925.125 Hz
    horizon_ms: float = 80.0  # time from a window's last sample to its last target (exolab horizon's rule; the
    # study's T = 5 samples 20 apart is 52 ms)
    n_targets: int = 5  # targets evenly spaced over the horizon, the last at horizon_ms
    # where the EMG comes from: "musculo", the excitations that make each user's MyoSuite/MoBL arm perform the
    # movement (tasks/musculo.py); "torque", the recorded joint torques split over 9 muscles by fixed moment arms
    # (about a third of the generation time; the simulated online rig's wearer, whose EMG is made in real time)
    emg_source: str = "musculo"
    so_hz: float = 100.0  # "musculo": rate of the inverse dynamics and static optimisation (interpolated between)
    passive_curve: str = "thelen"  # "musculo": the muscles' passive force-length curve static optimisation counts
    # on: Thelen 2003's (OpenSim's, the muscle MoBL was built with) or MuJoCo's with myo-sim's parameters

    def __post_init__(self):
        if self.emg_source not in EMG_SOURCES:
            raise ValueError(f"emg_source must be one of {', '.join(EMG_SOURCES)}, got {self.emg_source!r}")
        if self.passive_curve not in PASSIVE_CURVES:
            raise ValueError(f"passive_curve must be one of {', '.join(PASSIVE_CURVES)}, got {self.passive_curve!r}")
        if not self.horizon_ms > 0 or self.n_targets < 1:
            raise ValueError(f"horizon_ms must be > 0 and n_targets >= 1, got {self.horizon_ms}, {self.n_targets}")
        if self.cycles < 1:
            raise ValueError(f"cycles must be >= 1, got {self.cycles}")
        if self.target_stride < 1:
            raise ValueError(f"horizon_ms={self.horizon_ms} is shorter than {self.n_targets} EMG samples")

    @property
    def target_stride(self) -> int:
        """EMG samples between consecutive targets."""
        return horizon_samples(self.horizon_ms, self.n_targets)[1]

    @property
    def horizon(self) -> int:
        """EMG samples from a window's last sample to its last target (n_targets × target_stride)."""
        return horizon_samples(self.horizon_ms, self.n_targets)[0]


def horizon_samples(horizon_ms: float, n_targets: int = 5) -> tuple[int, int]:
    """(horizon, target stride) in EMG samples for targets evenly spaced up to `horizon_ms` ahead."""
    stride = int(round(horizon_ms * 1e-3 * S.EMG_HZ / n_targets))
    return stride * n_targets, stride


def encoder_reading(q: np.ndarray, cpr: int) -> np.ndarray:
    """What an incremental encoder of `cpr` counts per revolution reads for joint angles q (rad): q quantised."""
    step = 2 * np.pi / cpr
    return (np.round(np.asarray(q, np.float64) / step) * step).astype(np.float32)


def default_config() -> MyoConfig:
    """The study's 8 users × 14 movements × 5 repetitions, three cycles per repetition (the main job's data)."""
    return MyoConfig()


def study_config() -> MyoConfig:
    """The study's shot length: five cycles, ≈21 s per repetition (`exolab personalize --full`)."""
    return MyoConfig(cycles=5)


def small_config() -> MyoConfig:
    """Same 8 × 14 × 5 structure with quicker movements and two cycles per repetition, for tests and CI; its EMG is
    the torque read-out (the musculoskeletal EMG of these 560 repetitions takes about 6 minutes on 2 cores)."""
    return MyoConfig(move_s=(0.5, 0.8), rest_s=0.2, hold_s=0.2, cycles=2, pause_s=(0.2, 0.6), emg_source="torque")


@dataclasses.dataclass
class MyoDataset:
    tasks: TaskSet
    user: np.ndarray  # (112,) user index
    movement: np.ndarray  # (112,) movement index 0..13
    loaded: np.ndarray  # (112,) bool
    users: list[dict]  # per-user anthropometrics and traits
    raw: list | None = None  # raw[task][shot] = dict(emg, gyro, encoders) when keep_raw


def sample_users(key, n: int = 8) -> list[dict]:
    """The study's cohort: ages 24–30, heights 156–186 cm, masses 48–92 kg, two women."""
    rng = np.random.default_rng(np.asarray(jax.random.key_data(key)).ravel()[-1].item())
    heights = np.linspace(156, 186, n) + rng.uniform(-2, 2, n)
    bmi = rng.uniform(19.5, 26.5, n)
    masses = np.clip(bmi * (heights / 100) ** 2, 48, 92)
    female = np.zeros(n, bool)
    female[np.argsort(heights)[:2]] = True
    users = []
    for i in range(n):
        users.append({
            "height_cm": float(heights[i]), "mass_kg": float(masses[i]), "age": int(rng.integers(24, 31)),
            "female": bool(female[i]), "posture": "sitting" if rng.random() < 0.5 else "standing",
            "seed": int(rng.integers(1 << 31)),
        })
    return users


def user_traits(user: dict, cfg: MyoConfig) -> dict:
    """Physiology and habits drawn from the user's own seed."""
    rng = np.random.default_rng(user["seed"])
    return {
        "pace": rng.uniform(*cfg.move_s),
        "emd": rng.uniform(*cfg.emd_s),
        "gains": np.exp(rng.normal(0.0, cfg.gain_spread, len(MUSCLES))),
        "arms": MOMENT_ARMS * np.exp(rng.normal(0.0, 0.2, MOMENT_ARMS.shape)),
        "cocontraction": rng.uniform(*cfg.cocontraction),
        "amplitude": AMPLITUDE_DEG * rng.uniform(0.8, 1.1, 3),
        "joint_lag": rng.uniform(0.0, 0.35, 3),  # strategy: which joint leads in combined movements
        "crosstalk": rng.uniform(0.05, 0.25),
        # where this user's electrodes sit over the muscles: each channel picks up a user-specific blend
        "placement": np.eye(len(MUSCLES)) * (1 - (p := rng.uniform(0.2, 0.5)))
        + p * rng.dirichlet(np.full(len(MUSCLES), 0.5), len(MUSCLES)),
        "shifts_mm": rng.uniform(0.0, cfg.max_shift_mm, cfg.n_sessions),
        "shift_dirs": rng.normal(0.0, 1.0, (cfg.n_sessions, len(MUSCLES))),
        "session_of_movement": rng.permutation(np.arange(len(MOVEMENTS)) % cfg.n_sessions),
        "lean_deg": 10.0 if user["posture"] == "sitting" else 0.0,
    }


def _simulate(robot, model, in_axes, params, n_steps):
    """Batched closed-loop rollouts. params: dict of (B, ...) arrays; returns (q, gyro, tau_h) (B, n_steps, .)."""
    leaves, treedef = jax.tree_util.tree_flatten(in_axes)
    return _rollouts(robot, tuple(leaves), treedef, n_steps)(model, params)


@functools.lru_cache(maxsize=8)
def _rollouts(robot, axes_leaves, axes_treedef, n_steps):
    """The jitted, vmapped rollout for one robot, model batch layout and length (cached: a second dataset of the
    same shape in the same process skips tracing and compiling)."""
    dt = robot.dt
    c = robot.config

    def one(m, p):
        s = robot.reset_with(m, jax.random.PRNGKey(0))

        def ref(t):  # the sum of the repetition's cycles (C,): reach, hold, return, each at its own pace
            pace = p["pace"][:, None]  # (C, 1)
            up = t - c.ctrl_dt - p["onset"][:, None] - p["lag"][None] * pace  # (C, 3)
            down = up - pace - p["hold"]
            s_up = jnp.clip(up / pace, 0, 1)
            s_dn = jnp.clip(down / pace, 0, 1)
            mj = lambda x: 10 * x**3 - 15 * x**4 + 6 * x**5  # noqa: E731
            return p["q0"] + p["goal"] * jnp.sum(p["scale"][:, None] * (mj(s_up) - mj(s_dn)), axis=0)

        def body(s, t):
            q_ref = ref(t)
            q_ref_d = (ref(t + dt) - ref(t - dt)) / (2 * dt)
            g = robot.gravity_torque(m, s.data, q_ref)
            tau_h = (1 - p["assist"]) * g + 40.0 * (q_ref - s.data.qpos) + 4.0 * (q_ref_d - s.data.qvel)
            s = s.replace(data=s.data.replace(qfrc_applied=tau_h))
            u = p["assist"] * robot.pd_control(m, s, q_ref, q_ref_d)
            s = robot.step_with(m, s, u)
            return s, (s.data.qpos, s.obs[6:15], tau_h)

        return jax.lax.scan(body, s, jnp.arange(n_steps) * dt)[1]

    in_axes = jax.tree_util.tree_unflatten(axes_treedef, axes_leaves)
    return jax.jit(jax.vmap(one, in_axes=(in_axes, 0)))


@functools.cache
def _robot() -> exo3.Exo3:
    return exo3.Exo3()


def _band_noise(rng, n, sos):
    return scipy.signal.sosfilt(sos, rng.normal(size=(n, len(MUSCLES))), axis=0)


def activation(tau_h: np.ndarray, traits: dict) -> np.ndarray:
    """Muscle activations (T, 9) in [0, 1] from human joint torques (T, 3): each muscle's share of its capacity."""
    arms = traits["arms"]
    drive = np.maximum(tau_h @ arms, 0.0) / (np.abs(arms).T @ MAX_TORQUE_NM)
    return np.clip(drive * traits["gains"] + traits["cocontraction"], 0.0, 1.0)


def electrodes(source: np.ndarray, traits: dict, session: int, cfg: MyoConfig) -> np.ndarray:
    """Muscle sources (n, 9) → what the user's 9 electrodes pick up: placement blend, crosstalk, session shift."""
    shift = traits["shifts_mm"][session]
    gain = np.clip(1.0 - 0.03 * shift * traits["shift_dirs"][session], 0.3, 1.7)
    xtalk = traits["crosstalk"] * (1.0 + shift / cfg.max_shift_mm)
    n = len(MUSCLES)
    C = np.eye(n) + xtalk * (np.eye(n, k=1) + np.eye(n, k=-1) + 0.5 * np.eye(n, k=2) + 0.5 * np.eye(n, k=-2))
    return (source @ traits["placement"].T @ C) * gain


def carrier_bands() -> tuple[np.ndarray, np.ndarray]:
    """The two band-pass filters (sos) whose noise makes the EMG carrier: 60–450 Hz and 20–150 Hz (fatigue)."""
    return S.bandpass_sos(S.EMG_HZ, 60.0, 450.0, 2), S.bandpass_sos(S.EMG_HZ, 20.0, 150.0, 2)


def _emg(rng, tau_h, fs_sim, n_emg, traits, fatigue, session, cfg: MyoConfig) -> np.ndarray:
    """Raw EMG (n_emg, 9) in mV from human joint torques (T, 3) sampled at fs_sim."""
    act = activation(tau_h, traits)
    t_emg = np.arange(n_emg) / S.EMG_HZ
    t_sim = np.arange(len(act)) / fs_sim
    lead = np.stack([np.interp(t_emg + traits["emd"], t_sim, act[:, m]) for m in range(act.shape[1])], 1)
    hi_sos, lo_sos = carrier_bands()
    hi = _band_noise(rng, n_emg, hi_sos)
    lo = _band_noise(rng, n_emg, lo_sos)
    mix = 0.6 * fatigue
    source = lead * (1.0 + 0.3 * fatigue) * (np.sqrt(1 - mix) * hi / hi.std() + np.sqrt(mix) * lo / lo.std()) * 0.5
    emg = electrodes(source, traits, session, cfg)
    mains = cfg.mains_mv * (1 + session) * np.sin(2 * np.pi * 50.0 * t_emg + rng.uniform(0, 2 * np.pi))[:, None]
    return (emg + mains + cfg.noise_mv * rng.normal(size=emg.shape)).astype(np.float32)


def feature_options(cfg: MyoConfig) -> dict:
    """`signals.StreamingFeatures` keyword arguments of a configuration (the same offline and online)."""
    return {"envelope_hz": cfg.envelope_hz, "envelope_order": cfg.envelope_order}


def process_repetition(emg, gyro, enc, cfg: MyoConfig | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The causal pipeline (`signals.StreamingFeatures`) on one repetition → fused (N, 21) signal and (N, 3)
    joint-angle target at the EMG rate: the encoder reading held onto EMG time (the last three signal columns)."""
    fused = S.causal_features(emg, gyro, enc, **feature_options(cfg or default_config()))
    return fused, fused[:, -3:].copy()


def make_dataset(config: MyoConfig | None = None, key=None, keep_raw: bool = False, progress=None) -> MyoDataset:
    """Simulate and process all users × movements × repetitions (see the module docstring)."""
    cfg = config or default_config()
    key = jax.random.PRNGKey(0) if key is None else key
    users = sample_users(key, cfg.n_users)
    traits = [user_traits(u, cfg) for u in users]
    robot = _robot()
    entries = list(itertools.product(range(cfg.n_users), range(len(MOVEMENTS)), range(cfg.n_reps)))
    rng = np.random.default_rng(users[0]["seed"] + 1)
    B, C = len(entries), cfg.cycles
    pace = np.array([traits[u]["pace"] for u, _, _ in entries])[:, None] * rng.uniform(0.9, 1.1, (B, C))
    scale = rng.uniform(*cfg.cycle_scale, (B, C))
    pause = rng.uniform(*cfg.pause_s, (B, C))
    moving = np.stack([np.isin(np.arange(3), MOVEMENTS[mv][1]) for _, mv, _ in entries])  # (B, 3)
    lags = np.stack([traits[u]["joint_lag"] for u, _, _ in entries]) * moving
    goal = np.stack([np.deg2rad(traits[u]["amplitude"]) for u, _, _ in entries]) * moving
    cycle_s = (2 + lags.max(1, keepdims=True)) * pace + cfg.hold_s  # reach, hold and return of each cycle
    onset = cfg.rest_s + np.concatenate([np.zeros((B, 1)), np.cumsum(cycle_s + pause, 1)[:, :-1]], 1)
    length_s = onset[:, -1] + cycle_s[:, -1] + cfg.rest_s  # (B,): each repetition ends at rest
    n_steps = int(np.ceil((length_s.max() + 0.1) / robot.dt))
    q0 = np.tile(np.deg2rad(robot.config.init_qpos_deg), (B, 1))
    params = {
        "pace": pace.astype(np.float32), "onset": onset.astype(np.float32), "scale": scale.astype(np.float32),
        "lag": np.array(lags, np.float32), "goal": goal.astype(np.float32), "q0": q0.astype(np.float32),
        "hold": np.full(B, cfg.hold_s, np.float32), "assist": np.full(B, cfg.assistance, np.float32),
    }
    model, in_axes = exo3.users(
        robot, [users[u]["height_cm"] for u, _, _ in entries], [users[u]["mass_kg"] for u, _, _ in entries],
        [MOVEMENTS[mv][2] for _, mv, _ in entries],
    )
    lean = np.deg2rad([traits[u]["lean_deg"] for u, _, _ in entries])
    gravity = np.stack([9.81 * np.sin(lean), np.zeros_like(lean), -9.81 * np.cos(lean)], 1).astype(np.float32)
    model = model.tree_replace({"opt.gravity": jnp.asarray(gravity)})
    in_axes = in_axes.tree_replace({"opt.gravity": 0})
    q, gyro, tau = (np.asarray(x) for x in _simulate(robot, model, in_axes, params, n_steps))

    streams = [[None] * cfg.n_reps for _ in range(cfg.n_users * len(MOVEMENTS))]
    raw = [[None] * cfg.n_reps for _ in streams] if keep_raw else None
    jobs = []
    for i, (u, mv, r) in enumerate(entries):
        tr = traits[u]
        session = int(tr["session_of_movement"][mv])
        order = np.flatnonzero(tr["session_of_movement"] == session).tolist().index(mv)
        n500 = min(int(length_s[i] / robot.dt), n_steps)
        jobs.append({"user": u, "load_kg": MOVEMENTS[mv][2], "n500": n500,
                     "n_emg": int(n500 * robot.dt * S.EMG_HZ), "session": session,
                     "fatigue": (order * cfg.n_reps + r + 1) / (np.sum(tr["session_of_movement"] == session)
                                                               * cfg.n_reps),
                     "seed": users[u]["seed"] * 7919 + mv * 101 + r})
    if cfg.emg_source == "musculo":
        from tasks import musculo

        for i, j in enumerate(jobs):
            j["q"] = q[i, :j["n500"]]
        emgs = musculo.population_emg(users, traits, jobs, robot.dt, cfg)
    else:
        emgs = (_emg(np.random.default_rng(j["seed"]), tau[i, :j["n500"]], 1 / robot.dt, j["n_emg"],
                     traits[j["user"]], j["fatigue"], j["session"], cfg) for i, j in enumerate(jobs))
    for i, ((u, mv, r), job, emg) in enumerate(zip(entries, jobs, emgs, strict=True)):
        n500, fatigue, session = job["n500"], job["fatigue"], job["session"]
        t_imu = np.arange(int(n500 * robot.dt * S.IMU_HZ)) / S.IMU_HZ
        gyr = np.stack([np.interp(t_imu, np.arange(n500) * robot.dt, gyro[i, :n500, k]) for k in range(9)], 1)
        enc = encoder_reading(q[i, :n500], cfg.encoder_cpr)
        task = u * len(MOVEMENTS) + mv
        streams[task][r] = process_repetition(emg, gyr, enc, cfg)
        if keep_raw:
            raw[task][r] = {"emg": emg, "gyro": gyr.astype(np.float32), "encoders": enc, "fatigue": fatigue,
                            "session": session}
        if progress is not None:
            progress(i + 1, len(entries))
    names = tuple(f"user{u}/{MOVEMENTS[mv][0]}" for u in range(cfg.n_users) for mv in range(len(MOVEMENTS)))
    ts = from_streams(streams, cfg.window, cfg.horizon, cfg.target_stride, names)
    user = np.repeat(np.arange(cfg.n_users), len(MOVEMENTS))
    movement = np.tile(np.arange(len(MOVEMENTS)), cfg.n_users)
    loaded = np.array([MOVEMENTS[m][2] > 0 for m in movement])
    return MyoDataset(ts, user, movement, loaded, users, raw)


SCENARIOS = ("new_repetitions", "new_movements", "new_users", "new_users_new_movements")


def scenario_split(ds: MyoDataset, scenario: str, seed: int = 0, movement_split: str = "load") -> dict:
    """Train/test pools of one adaptation scenario: dict of train_tasks, test_tasks, train_shots, test_shots.

    new_repetitions: every task, 4 shots to train and 1 to test (by repetition): the test repetition's first
    and second halves in time are its support and query segments, shots of `scenario_tasks(ds, scenario)`;
    new_movements: unloaded → loaded movements (movement_split="load"), or a random 11:3 split ("random");
    new_users: 6 users train, 2 test; new_users_new_movements: six users unloaded → two users loaded.
    """
    rng = np.random.default_rng(seed)
    n_shots = ds.tasks.n_shots
    all_tasks = np.arange(ds.tasks.n_tasks)
    users = rng.permutation(np.unique(ds.user))
    train_users, test_users = users[:6], users[6:]
    shots = rng.permutation(n_shots)
    every = np.arange(n_shots)
    if scenario == "new_repetitions":
        halves = n_shots + 2 * shots[0] + np.arange(2)
        return {"train_tasks": all_tasks, "test_tasks": all_tasks, "train_shots": shots[1:], "test_shots": halves}
    if scenario == "new_movements":
        if movement_split == "load":
            train = ~ds.loaded
        elif movement_split == "random":
            train = np.isin(ds.movement, rng.permutation(len(MOVEMENTS))[:11])
        else:
            raise ValueError(f"movement_split must be 'load' or 'random', got {movement_split!r}")
        return {"train_tasks": all_tasks[train], "test_tasks": all_tasks[~train], "train_shots": every,
                "test_shots": every}
    if scenario == "new_users":
        tr = np.isin(ds.user, train_users)
        return {"train_tasks": all_tasks[tr], "test_tasks": all_tasks[~tr], "train_shots": every, "test_shots": every}
    if scenario == "new_users_new_movements":
        tr = np.isin(ds.user, train_users) & ~ds.loaded
        te = np.isin(ds.user, test_users) & ds.loaded
        return {"train_tasks": all_tasks[tr], "test_tasks": all_tasks[te], "train_shots": every, "test_shots": every}
    raise ValueError(f"unknown scenario {scenario!r}; choose one of {', '.join(SCENARIOS)}")


def scenario_tasks(ds: MyoDataset, scenario: str) -> TaskSet:
    """The task set a scenario's split indexes: the dataset's, and for new_repetitions with every shot's two
    halves in time appended (shot s of n: shots n + 2s and n + 2s + 1), so that a held-out repetition gives
    disjoint support and query segments. Windows never straddle the halves."""
    ts = ds.tasks
    if scenario != "new_repetitions":
        return ts
    sig, tgt, lengths = (np.asarray(a) for a in (ts.signals, ts.targets, ts.lengths))
    n_tasks, n, L = sig.shape[:3]
    sig2 = np.empty((n_tasks, 2 * n) + sig.shape[2:], sig.dtype)
    tgt2 = np.empty((n_tasks, 2 * n) + tgt.shape[2:], tgt.dtype)
    len2 = np.empty((n_tasks, 2 * n), lengths.dtype)
    for t in range(n_tasks):
        for s in range(n):
            half = int(lengths[t, s]) // 2
            for j, (a, b) in enumerate(((0, half), (half, int(lengths[t, s])))):
                if b - a < ts.window + ts.horizon:
                    raise ValueError(f"half of shot {s} of task {t} has {b - a} samples, fewer than window "
                                     f"{ts.window} + horizon {ts.horizon}")
                for src, dst in ((sig, sig2), (tgt, tgt2)):
                    dst[t, 2 * s + j, : b - a] = src[t, s, a:b]
                    dst[t, 2 * s + j, b - a :] = src[t, s, b - 1]  # edge padding, never sampled
                len2[t, 2 * s + j] = b - a
    cat = lambda a, b: jnp.asarray(np.concatenate([a, b], 1))  # noqa: E731
    return ts.replace(signals=cat(sig, sig2), targets=cat(tgt, tgt2), lengths=cat(lengths, len2))
