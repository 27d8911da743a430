"""Write docs/gallery.md: every figure under results/ with what it shows and the command that made it.

    python docs/gallery.py          (or `make gallery`)

The figures are the recorded runs' own (results/README.md names their machines and dates); this script only
lists them, and fails where a figure has no caption here or a caption has no figure.
"""

from __future__ import annotations

import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]

# (section, docs page, [(folder under results/, the command that made it, {figure: what it shows})])
GALLERY = [
    ("S1 · myoelectric personalisation", "s1_personalisation.md", [
        ("scenarios_h100", "exolab scenarios --epochs 4000 --seeds 5 --eval-every 100", {
            "fig5.png": "MAML against the standalone model over 5 seeds, new users with new movements (the "
                        "study's Fig. 5; one H100, the first of the four scenarios)"}),
        ("scenarios_4000/v1", "exolab scenarios --scenarios new_users_new_movements --epochs 4000 --seeds 5 "
                              "--outer-lr 1e-3 --outer-clip 1.0 --outer-decay cosine --no-kinematics-only", {
            "fig5.png": "the stable variant over the study's 4000 epochs (outer Adam 1e-3, meta-gradient clipped, "
                        "cosine decay; 5 seeds, one H100): MAML and the standalone model, training and test"}),
        ("s1_horizon", "exolab horizon --decoders --horizons 52,80,250", {
            "horizon.png": "joint-angle RMSE on the unseen users against the prediction horizon, for the "
                           "encoder extrapolations and the learners",
            "h80ms/prediction.png": "a held-out prediction of the personalised decoder at the 80 ms horizon"}),
        ("personalize", "exolab personalize (make run)", {
            "curves.png": "the main job: query loss of MAML, its encoders-only twin and the pooled model against "
                          "epochs, and the final loss of constant-acceleration extrapolation and the pooled ridge",
            "prediction.png": "the main job (EMG from each user's MyoSuite/MoBL arm): a held-out prediction of the "
                              "personalised decoder, 80 ms ahead"}),
        ("s1_sensitivity", "python benchmarks/s1_sensitivity.py --out results/s1_sensitivity", {
            "sensitivity.png": "what the EMG adds to the ridge regression on the IMU and encoders, for each variant "
                               "of the simulated physiology (delay, co-contraction, noise, envelope)"}),
        ("personalize_ninapro/calibrated", "exolab personalize --data ninapro --seeds 3", {
            "curves.png": "NinaPro DB1, targets relative to the rest posture: query loss of every learner against "
                          "epochs",
            "prediction.png": "NinaPro DB1, calibrated: a held-out subject's glove channels and the predictions"}),
        ("personalize_ninapro/raw", "exolab personalize --data ninapro --seeds 3 --no-calibration", {
            "curves.png": "NinaPro DB1, raw glove units: query loss of every learner against epochs",
            "prediction.png": "NinaPro DB1, raw glove units: a held-out prediction"}),
        ("adaptation_ninapro_cpu", "python benchmarks/adaptation_variants.py --data ninapro --seeds 3 --epochs 100 "
         "--variants adam10", {
             "curves_adam10.png": "MAML with a 10-step Adam inner loop on NinaPro DB1: learning curves over 3 "
                                  "seeds"}),
    ]),
    ("S3 · FES-driven elbow extension", "s3_fes.md", [
        (f"rl_fes_study/{arm}/seed{seed}", f"python benchmarks/fes_study.py --out results/rl_fes_study --seeds 3 "
         f"(exolab rl --env fes --fes-arm {arm} --seed {seed})", {
             "fes_reach.png": f"PPO at the FES study's budget trained on the {label}, seed {seed}, on the MJX arm: "
                              "the 10 repetitions per target with settling times starred over the first "
                              "repetition's biceps and triceps pulse widths, and the voluntary spasm at 1.7 s "
                              "(the study's Fig. 1 and 2)",
             "learning_curve.png": f"PPO trained on the {label}, seed {seed}: training return against "
                                   "environment steps (one episode per iteration)"})
        for arm, label in (("model", "learned arm model"), ("mjx", "MJX arm")) for seed in range(3)] + [
        (f"rl_fes_study_current/{arm}/seed{seed}", "python benchmarks/fes_study.py --out "
         f"results/rl_fes_study_current --seeds 3 --ppo-variant current (exolab rl --env fes --fes-arm {arm} --seed "
         f"{seed} --ppo-variant current)", {
             "fes_reach.png": f"the Brax-matching PPO at the FES study's budget trained on the {label}, seed {seed}, "
                              "on the MJX arm: repetitions, pulse widths and the voluntary spasm",
             "learning_curve.png": f"the Brax-matching PPO trained on the {label}, seed {seed}: training return "
                                   "against environment steps"})
        for arm, label in (("model", "learned arm model"), ("mjx", "MJX arm")) for seed in range(3)]),
    ("S3 / S4 · reinforcement learning", "s4_laparoscope.md", [
        ("rl_lap_reach_qppo", "exolab rl --env lap_reach_shaped --algo qppo", {
            "learning_curve.png": "Q-PPO on the laparoscope reach: training return against environment steps",
            "lap_success.png": "the trained Q-PPO agent's success rate in each of the four target regions"}),
        ("ppo_vs_brax_cpu", "python benchmarks/ppo_vs_brax.py --envs inverted_pendulum --seeds 3 --num-envs 32 "
         "--steps 51200 --num-evals 11 --eval-envs 16", {
             "run1_perstep_reset/ppo_vs_brax.png": "our PPO with per-step resets against Brax's ppo.train on "
                                                   "inverted_pendulum (results/ppo_vs_brax_cpu/README.md: the "
                                                   "commit it ran)",
             "run2/ppo_vs_brax.png": "our PPO's defaults against its earlier behaviour (LEGACY) on "
                                     "inverted_pendulum (results/ppo_vs_brax_cpu/README.md: its variants)",
             "run3/ppo_vs_brax.png": "our PPO's defaults against Brax's ppo.train in one process on "
                                     "inverted_pendulum"}),
        ("ppo_vs_brax_cpu/ablations_inverted_pendulum", "python benchmarks/ppo_vs_brax.py --envs inverted_pendulum "
         "--seeds 3 --num-envs 32 --steps 51200 --num-evals 11 --eval-envs 16 --no-brax --threshold 951.2 "
         "--variant ours --variant ... (results/ppo_vs_brax_cpu/README.md)", {
             "ppo_vs_brax.png": "single-item ablations of our PPO on inverted_pendulum (value and gradient clipping, "
                                "Gaussian head, orthogonal init, GAE once per rollout, statistics order)"}),
        ("ppo_vs_brax_cpu/inverted_double_pendulum", "python benchmarks/ppo_vs_brax.py --envs inverted_double_pendulum "
         "--seeds 3 --num-envs 32 --steps 256000 --num-evals 21 --eval-envs 16", {
             "ppo_vs_brax.png": "our PPO against Brax's ppo.train on inverted_double_pendulum, one process"}),
        ("ppo_vs_brax_cpu/inverted_double_pendulum_throughput", "python benchmarks/ppo_vs_brax.py --envs "
         "inverted_double_pendulum --seeds 3 --num-envs 32 --steps 64000 --num-evals 6 --eval-envs 16", {
             "ppo_vs_brax.png": "the first 64,000 steps of inverted_double_pendulum again, for the throughput"}),
        ("ppo_vs_brax_cpu/masked_inverted_double_pendulum", "python benchmarks/ppo_vs_brax.py --envs "
         "inverted_double_pendulum --seeds 3 --num-envs 32 --steps 256000 --num-evals 21 --eval-envs 16 --no-brax "
         "--threshold 1142.54 --variant ours", {
             "ppo_vs_brax.png": "our PPO with time limits masked (the default now) on inverted_double_pendulum"}),
        ("ppo_vs_brax_cpu/masked_inverted_pendulum", "python benchmarks/ppo_vs_brax.py --envs inverted_pendulum "
         "--seeds 3 --num-envs 32 --steps 51200 --num-evals 11 --eval-envs 16 --no-brax --threshold 951.2 "
         "--variant ours", {
             "ppo_vs_brax.png": "our PPO with time limits masked (the default now) on inverted_pendulum"}),
        ("ppo_vs_brax_cpu/reacher", "python benchmarks/ppo_vs_brax.py --envs reacher --seeds 3 --num-envs 32 "
         "--steps 665600 --num-evals 14 --eval-envs 16", {
             "ppo_vs_brax.png": "our PPO (time limits bootstrapped) against Brax's ppo.train on reacher, 3 seeds"}),
        ("ppo_vs_brax_cpu/reacher_6seeds", "python benchmarks/ppo_vs_brax.py --envs reacher --seeds 6 --num-envs 32 "
         "--steps 665600 --num-evals 14 --eval-envs 16", {
             "ppo_vs_brax.png": "our PPO (time limits bootstrapped) against Brax's ppo.train on reacher, 6 seeds"}),
        ("ppo_vs_brax_cpu/ablations_reacher_6seeds", "python benchmarks/ppo_vs_brax.py --envs reacher --seeds 6 "
         "--num-envs 32 --steps 665600 --num-evals 14 --eval-envs 16 --no-brax --threshold -64.18 "
         "--variant mask:truncation=mask --variant brax", {
             "ppo_vs_brax.png": "reacher: our PPO with Brax's time-limit masking, and with its advantage formula too"}),
    ] + [
        (f"ppo_vs_brax_gpu/{env}", f"python benchmarks/ppo_vs_brax.py --envs {env} --steps {steps} --seeds 3 "
         f"--num-envs 2048 --num-evals {evals} --eval-envs 128 (results/ppo_vs_brax_gpu/device_run.sh, one H200)", {
             "ppo_vs_brax.png": f"our PPO against Brax's ppo.train at Brax's scale (2048 environments) on {env}, "
                                "one GPU, 3 seeds"})
        for env, steps, evals in (("inverted_pendulum", 1966080, 13), ("inverted_double_pendulum", 5898240, 13),
                                  ("reacher", 9830400, 7))
    ]),
    ("S5 · gait-phase detection", "s5_gait.md", [
        ("gait_cpu", "exolab gait --data ../shared/data --sweep-units 8,16,32,54,96", {
            "trace_synthetic.png": "a synthetic test walk: the LSTM's phase decisions and heel strikes against "
                                   "the reference",
            "trace_gaitmap_bout1.png": "gaitmap's two-foot walk: decisions and detected heel strikes",
            "trace_mobgap_001.png": "mobgap's lower-back recording: decisions and detected heel strikes",
            "delays.png": "heel-strike detection delays per experiment",
            "units_sweep.png": "accuracy against LSTM units, synthetic to synthetic (the thesis's Figure 9)",
            "stimulation.png": "the decisions streamed to two simulated stimulator nodes over TCP: commands and "
                               "pulses"}),
    ]),
    ("S6 · EEG motor imagery", "s6_bci.md", [
        ("bci_eegmmidb_baselines_perm100", "exolab bci --data ../shared/data/eegmmidb --decoders none --protocols "
         "within,cross,cv5,study_within,study_pooled --permutations 100", {
             "confusion_baselines.png": "CSP + LDA and tangent space + LR on the real EEGMMIDB subjects: "
                                        "confusion matrices"}),
        ("bci_eegmmidb_within3_300", "exolab bci --data ../shared/data/eegmmidb --decoders eegnet,astgcn,cnn_lstm "
         "--protocols within --no-baselines --optimizers adam --lrs 0.001 --epochs 300 --batch 16", {
             "curves_within.png": "EEGNet, ASTGCN and CNN-LSTM on EEGMMIDB, split by run, Adam 1e-3, 300 epochs: "
                                  "training and validation curves",
             "confusion_within.png": "the three decoders on EEGMMIDB, split by run: test confusion matrices"}),
        ("bci_eegmmidb_cross3_300", "exolab bci --data ../shared/data/eegmmidb --decoders eegnet,astgcn,cnn_lstm "
         "--protocols cross --no-baselines --optimizers adam --lrs 0.001 --epochs 300 --batch 16", {
             "curves_cross.png": "the three decoders on EEGMMIDB leave-one-subject-out, 300 epochs: training and "
                                 "validation curves",
             "confusion_cross.png": "the three decoders on a new EEGMMIDB subject: test confusion matrices"}),
        ("bci_eegmmidb_grid300", "exolab bci --data ../shared/data/eegmmidb --protocols study_pooled,study_within "
         "--optimizers adam,radam --lrs 1e-3,5e-4 --epochs 300 --batch 16 --no-baselines", {
             "curves_study_within.png": "the study's grid (Adam/RAdam × 1e-3/5e-4) under its 80/20 trial split per "
                                        "subject: training and validation curves, one row per decoder",
             "confusion_study_within.png": "the study's grid under its 80/20 trial split: test (= validation) "
                                           "confusion matrices",
             "curves_study_pooled.png": "the study's grid trained on S1–S3 pooled (its 80/20 split): training and "
                                        "validation curves, one row per decoder",
             "confusion_study_pooled.png": "the pooled training's grid: confusion matrices pooled over the pooled "
                                           "20 % and the held-out S4"}),
        ("bci_eegmmidb_adam_radam300", "exolab bci --data ../shared/data/eegmmidb --decoders eegnet,cnn_lstm "
         "--protocols within --no-baselines --optimizers adam,radam --lrs 0.001,0.0005 --epochs 300 --batch 16", {
             "curves_within.png": "CNN-LSTM and EEGNet on EEGMMIDB, split by run, Adam and RAdam: training and "
                                  "validation curves",
             "confusion_within.png": "CNN-LSTM and EEGNet on EEGMMIDB, Adam and RAdam: test confusion matrices"}),
        ("bci_h100", "exolab bci", {
            "curves_within.png": "the three decoders within-subject on synthetic data, 300 epochs on one H100: "
                                 "training and validation curves",
            "confusion_within.png": "the three decoders within-subject: test confusion matrices",
            "curves_cross.png": "the three decoders leave-one-subject-out, 15 epochs: training and validation "
                                "curves",
            "confusion_cross.png": "the three decoders leave-one-subject-out: test confusion matrices"}),
        ("bci_cpu_grid", "exolab bci --subjects 3 --window mi --protocols within --decoders astgcn --optimizers "
         "adam,radam --lrs 1e-3,5e-4 --epochs 10 --no-demo", {
             "curves_within.png": "ASTGCN under Adam and RAdam at two learning rates (a 10-epoch smoke run)"}),
        ("bci_cpu_radam60", "exolab bci --subjects 3 --window mi --protocols within --decoders astgcn --optimizers "
         "adam,radam --lrs 1e-3 --epochs 60 --no-demo", {
             "curves_within.png": "ASTGCN under Adam against RAdam at 60 epochs"}),
        ("bci_cpu_cross", "exolab bci --subjects 3 --window mi --protocols cross --epochs 30 --no-demo", {
            "curves_cross.png": "the three decoders leave-one-subject-out at 30 epochs: curves",
            "confusion_cross.png": "the three decoders leave-one-subject-out at 30 epochs: confusion matrices"}),
    ]),
    ("The hardware bridge", "bridge.md", [
        ("bridge_sim", "exolab bridge --sim --experiment tracking", {
            "tracking.png": "exo3 through the bridge's control loop against pure simulation: joint angles"}),
        ("bridge_personalize/sgd2_study", "exolab bridge --sim --max-unacked 100", {
            "figure6.png": "online personalisation with the study's adaptation (2 SGD steps): Figure 6's measures "
                           "before and after",
            "session.png": "the study's adaptation: the session's traces through the bridge"}),
        ("bridge_personalize/adam10", "exolab bridge --sim --max-unacked 100 --adapt-steps 10 --adapt-optimizer adam "
         "--adapt-lr 1e-3 --adapt-rest-s 6", {
             "figure6.png": "10 Adam steps: Figure 6's measures before and after",
             "session.png": "10 Adam steps: the session's traces"}),
        ("bridge_personalize/oracle", "exolab bridge --sim --max-unacked 100 --oracle", {
            "figure6.png": "the displayed movement as the reference (the upper bound): Figure 6's measures",
            "session.png": "the oracle reference: the session's traces"}),
    ]),
]


def render() -> str:
    lines = ["# Figure gallery", "",
             "Every figure of the recorded runs in `results/`: what it shows and the command that made it "
             "(`results/README.md` names each run's machine and date, the system's page its versions and "
             "numbers). Written by `python docs/gallery.py` (`make gallery`).", ""]
    for section, page, runs in GALLERY:
        lines += [f"## {section}", "", f"More on [{page}]({page}).", ""]
        for folder, command, figures in runs:
            for name, caption in figures.items():
                path = f"../results/{folder}/{name}"
                lines += [f"![{caption}]({path})", "", f"{caption[0].upper()}{caption[1:]}. `{command}`", ""]
    return "\n".join(lines)


def check() -> list[str]:
    """Figures under results/ without a caption here, and captions without a figure."""
    listed = {f"{folder}/{name}" for _, _, runs in GALLERY for folder, _, figures in runs for name in figures}
    present = {str(p.relative_to(ROOT / "results")) for p in (ROOT / "results").rglob("*.png")}
    return ([f"no caption for results/{p}" for p in sorted(present - listed)]
            + [f"no figure results/{p}" for p in sorted(listed - present)])


def main() -> int:
    problems = check()
    if problems:
        print("\n".join(problems), file=sys.stderr)
        return 1
    (ROOT / "docs" / "gallery.md").write_text(render())
    print(f"wrote {ROOT / 'docs' / 'gallery.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
