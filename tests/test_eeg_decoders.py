"""EEG decoders (shapes, no NaN, jitted, gradients vs finite differences), metrics, and a tiny training run."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from learners import classification_metrics as CM
from learners import eeg_train as ET
from learners.networks.eeg_decoders import NAMES, make_decoder, max_norm, n_params
from tasks import eeg as EEG
from tasks import eeg_preprocess as PP
from tasks import eeg_splits as SP
from tasks import eeg_synth


@pytest.mark.parametrize("name", NAMES)
def test_decoder_shapes_train_and_eval(name):
    x = jax.random.normal(jax.random.PRNGKey(0), (3, 22, 500))
    model = make_decoder(name, adjacency=EEG.adjacency())
    # jitted throughout: op by op, the initialisation and the forward passes take longer
    v = jax.jit(lambda k, x: model.init(k, x, train=False))({"params": jax.random.PRNGKey(1),
                                                               "dropout": jax.random.PRNGKey(2)}, x)
    out = jax.jit(lambda v, x: model.apply(v, x, train=False))(v, x)
    assert out.shape == (3, 4) and bool(jnp.isfinite(out).all())
    out_t, upd = jax.jit(lambda v, x, k: model.apply(v, x, train=True, rngs={"dropout": k},
                                                     mutable=["batch_stats"]))(v, x, jax.random.PRNGKey(3))
    assert out_t.shape == (3, 4) and "batch_stats" in upd
    assert n_params(v["params"]) > 1000


def test_eegnet_published_sizes_and_max_norm():
    v = jax.jit(make_decoder("eegnet").init)(jax.random.PRNGKey(0), jnp.zeros((1, 22, 1000)))["params"]
    assert v["Conv_0"]["kernel"].shape == (1, 64, 1, 8)  # F1 = 8 temporal filters of 64 samples
    assert v["depthwise"]["kernel"].shape == (22, 8, 2)  # D = 2 spatial filters per temporal filter
    assert v["Conv_2"]["kernel"].shape == (1, 1, 16, 16)  # F2 = 16 pointwise
    big = jax.tree.map(lambda a: a * 100.0, v)
    c = max_norm("eegnet", big)
    assert float(jnp.linalg.norm(c["depthwise"]["kernel"], axis=0).max()) <= 1.0 + 1e-5
    assert float(jnp.linalg.norm(c["dense"]["kernel"], axis=0).max()) <= 0.25 + 1e-5


@pytest.mark.parametrize("name", NAMES)
def test_gradient_matches_finite_differences(name):
    """Directional derivative of the eval-mode loss vs a central difference, in float64."""
    with jax.enable_x64(True):
        x = jax.random.normal(jax.random.PRNGKey(0), (2, 22, 300), jnp.float64)
        y = jnp.array([1, 3])
        model = make_decoder(name, dropout=0.0, adjacency=EEG.adjacency(),
                             **({"lstm_dtype": jnp.float64} if name == "cnn_lstm" else {}))
        v = jax.tree.map(lambda a: a.astype(jnp.float64),
                         jax.jit(lambda k, x: model.init(k, x, train=False))(jax.random.PRNGKey(1), x))

        @jax.jit  # one program each for the loss and its gradient; op by op, ASTGCN took ~100 s on 2 cores
        def loss(p):
            lg = model.apply({**v, "params": p}, x, train=False)
            return -jnp.mean(jax.nn.log_softmax(lg)[jnp.arange(2), y])

        p = v["params"]
        leaves, tree = jax.tree.flatten(p)
        keys = jax.random.split(jax.random.PRNGKey(2), len(leaves))
        d = jax.tree.unflatten(tree, [jax.random.normal(k, a.shape, jnp.float64) for a, k in zip(leaves, keys,
                                                                                               strict=True)])
        g = jax.jit(jax.grad(loss))(p)
        analytic = sum(float(jnp.vdot(a, b)) for a, b in zip(jax.tree.leaves(g), jax.tree.leaves(d), strict=True))
        eps = 1e-6
        shift = lambda s: jax.tree.map(lambda a, b: a + s * eps * b, p, d)  # noqa: E731
        numeric = (float(loss(shift(1))) - float(loss(shift(-1)))) / (2 * eps)
    assert abs(analytic - numeric) <= 1e-3 * abs(numeric) + 1e-6, (analytic, numeric)


def test_metrics_known_values():
    y = np.array([0, 0, 1, 1, 2, 2, 3, 3])
    assert CM.accuracy(y, y) == 1.0 and CM.cohen_kappa(y, y, 4) == pytest.approx(1.0)
    assert CM.macro_f1(y, y, 4) == pytest.approx(1.0)
    p = np.array([0, 1, 1, 1, 2, 2, 3, 0])
    assert CM.accuracy(y, p) == 0.75
    # p_o = 0.75, p_e = (2·2 + 2·3 + 2·2 + 2·1)/64 = 16/64 → κ = (0.75 − 0.25)/0.75
    assert CM.cohen_kappa(y, p, 4) == pytest.approx(2 / 3)
    assert CM.macro_f1(y, p, 4) == pytest.approx(np.mean([0.5, 0.8, 1.0, 2 / 3]))  # 2·tp / (n_pred + n_true)
    assert CM.confusion(y, p, 4).sum() == 8 and CM.confusion(y, p, 4)[0, 1] == 1
    r = CM.mcnemar(np.zeros(20, int), np.r_[np.zeros(10), np.ones(10)], np.ones(20))  # A right 10×, B never
    assert (r["a_only"], r["b_only"]) == (10, 0) and r["p"] == pytest.approx(2 * 0.5**10)
    assert CM.mcnemar(y, y, y)["p"] == 1.0
    assert r["chi2"] == pytest.approx((10 - 1) ** 2 / 10)  # continuity-corrected χ²
    a = np.r_[np.zeros(15), np.ones(5), np.zeros(30)]  # A right on 15 where B is wrong, B right on 5 of A's
    b = np.r_[np.ones(15), np.zeros(5), np.zeros(30)]
    r = CM.mcnemar(np.zeros(50, int), a, b)
    assert (r["a_only"], r["b_only"], r["chi2"]) == (15, 5, pytest.approx(81 / 20))
    assert r["p_chi2"] == pytest.approx(stats.chi2.sf(81 / 20, 1)) and r["p"] == pytest.approx(
        stats.binomtest(5, 20).pvalue)


def test_mcnemar_table_pairs_decoders_trained_alike_and_settings_of_one_decoder():
    from exolab.bci import mcnemar_table

    y = {"within": np.zeros(20, int)}
    right, wrong = np.zeros(20, int), np.ones(20, int)
    preds = {("within", "astgcn", "adam", 1e-3): right, ("within", "astgcn", "radam", 1e-3): wrong,
             ("within", "eegnet", "adam", 1e-3): wrong, ("within", "eegnet", "radam", 1e-3): wrong}
    md, rows = mcnemar_table(preds, y)
    pairs = {(r["a"]["decoder"], r["a"]["optimizer"], r["b"]["decoder"], r["b"]["optimizer"]): r for r in rows}
    # two decoders under each setting + two settings of each decoder; astgcn/adam vs eegnet/radam is no pair
    assert set(pairs) == {("astgcn", "adam", "eegnet", "adam"), ("astgcn", "radam", "eegnet", "radam"),
                          ("astgcn", "adam", "astgcn", "radam"), ("eegnet", "adam", "eegnet", "radam")}
    r = pairs[("astgcn", "adam", "astgcn", "radam")]
    assert (r["a_only"], r["b_only"]) == (20, 0) and r["p"] == pytest.approx(2 * 0.5**20)
    assert pairs[("eegnet", "adam", "eegnet", "radam")]["p"] == 1.0
    assert "| within | astgcn adam 0.001 | astgcn radam 0.001 | 20 | 0 |" in md


def test_results_table_gives_mean_sd_over_folds_and_each_fold():
    from exolab.bci import results_table

    rows = [{"protocol": "cross", "decoder": "eegnet", "optimizer": "adam", "lr": 1e-3, "fold": f, "accuracy": a,
             "macro_f1": 0.3, "kappa": 0.1, "best_epoch": 10} for f, a in (("S1", 0.2), ("S2", 0.4))]
    row = next(x for x in results_table(rows, "x").splitlines() if x.startswith("| cross"))
    assert row == "| cross | eegnet | adam | 0.001 | 30.0 ± 10.0 | 0.300 | 0.100 ± 0.000 | 10 | S1 20.0, S2 40.0 |"


@pytest.fixture(scope="module")
def two_subjects():
    t = EEG.Trials.concat([EEG.trials(eeg_synth.recording(0, s, ss), EEG.WINDOW_MI_S, exclude_rejected=True)
                           for s in (1, 7) for ss in (0, 1)])  # two of the clearer synthetic subjects
    return t, PP.filter_trials(t.x)


def test_training_learns_and_keeps_best(two_subjects, tmp_path):
    """The CNN-LSTM on two synthetic subjects (within-subject, 8 epochs) beats chance clearly on held-out session E."""
    t, x = two_subjects
    folds = SP.within_subject(t)
    st = SP.stack(folds, 32)
    cfg = ET.TrainConfig(epochs=8, batch=32)
    fitted = ET.fit("cnn_lstm", x, t.y, st, cfg, jax.random.PRNGKey(0), checkpoint_dir=tmp_path, progress=False)
    assert fitted.curves["val_acc"].shape == (2, 8)
    best = fitted.curves["val_acc"][np.arange(2), fitted.best_epoch]
    np.testing.assert_allclose(best, fitted.curves["val_acc"].max(1))
    pred = ET.predict(fitted, x, st["test"], cfg)
    acc = np.mean([CM.accuracy(t.y[f.test], pred[i][st["test_mask"][i]]) for i, f in enumerate(folds)])
    assert acc > 0.4, acc
    # a rerun resumes from the final checkpoint: nothing left to train, same parameters
    again = ET.fit("cnn_lstm", x, t.y, st, cfg, jax.random.PRNGKey(0), checkpoint_dir=tmp_path, progress=False)
    np.testing.assert_array_equal(again.best_epoch, fitted.best_epoch)
    np.testing.assert_allclose(jax.tree.leaves(again.variables)[0], jax.tree.leaves(fitted.variables)[0])


def test_scanned_epoch_equals_the_host_loop(two_subjects, optimised_compile):
    """epoch_mode 'scan' (one jitted lax.scan per epoch, the CNN-LSTM's accelerator default) trains what the
    per-minibatch host loop trains: same curves and parameters up to float rounding (folds vmapped). (Not
    EEGNet: its first batch-norm bias gets a gradient of pure rounding noise — the next batch norm removes any
    shift — which Adam scales to full steps, so that one leaf differs between any two programs.)"""
    t, x = two_subjects
    st = SP.stack(SP.within_subject(t), 32)
    cfg = ET.TrainConfig(epochs=2, batch=32)
    fits = [ET.fit("cnn_lstm", x, t.y, st, cfg, jax.random.PRNGKey(1), fold_mode="vmap", epoch_mode=m,
                   progress=False, compiler_options=optimised_compile)
            for m in ("host", "scan")]
    for c in ("train_loss", "val_loss"):
        np.testing.assert_allclose(fits[1].curves[c], fits[0].curves[c], rtol=1e-4)
    for c in ("train_acc", "val_acc"):  # float rounding may flip a trial or so
        np.testing.assert_allclose(fits[1].curves[c], fits[0].curves[c], atol=0.04)
    diff = max(float(np.abs(a - b).max()) for a, b in
               zip(jax.tree.leaves(fits[1].variables), jax.tree.leaves(fits[0].variables), strict=True))
    assert diff < 1e-4, diff  # a single Adam step moves parameters by ~1e-3
    with pytest.raises(ValueError, match="epoch_mode"):
        ET.fit("eegnet", x, t.y, st, cfg, jax.random.PRNGKey(1), epoch_mode="jit", progress=False)
    with pytest.raises(jax.errors.JaxRuntimeError, match="xla_no_such_option"):  # the options reach XLA
        ET.fit("cnn_lstm", x, t.y, st, cfg, jax.random.PRNGKey(1), fold_mode="vmap", epoch_mode="scan",
               progress=False, compiler_options={"xla_no_such_option": 1})


def test_epoch_mode_default_scans_only_the_cnn_lstm_on_an_accelerator(monkeypatch):
    assert {ET.epoch_mode_default(n) for n in ("eegnet", "astgcn", "cnn_lstm")} == {"host"}  # this CPU
    monkeypatch.setattr(ET.jax, "default_backend", lambda: "gpu")
    assert [ET.epoch_mode_default(n) for n in ("eegnet", "astgcn", "cnn_lstm")] == ["host", "host", "scan"]


def test_bad_config_errors():
    with pytest.raises(ValueError, match="adam"):
        ET.TrainConfig(optimizer="sgd")
    with pytest.raises(ValueError, match="unknown EEG decoder"):
        make_decoder("eegnet2")


def test_astgcn_takes_the_electrode_graph_as_an_argument():
    """The montage is data: ASTGCN refuses to run without its graph or with one of the wrong size, uses the
    graph it is given, and a `Fitted` rebuilds the decoder with the graph it was trained with."""
    with pytest.raises(ValueError, match="electrode graph"):
        make_decoder("astgcn")
    x = jax.random.normal(jax.random.PRNGKey(0), (2, 22, 200))
    with pytest.raises(ValueError, match=r"\(22, 22\) electrode graph"):
        make_decoder("astgcn", adjacency=EEG.adjacency()[:21, :21]).init(jax.random.PRNGKey(1), x)
    graph = EEG.adjacency()
    model = make_decoder("astgcn", adjacency=graph)
    v = jax.jit(lambda k, x: model.init(k, x, train=False))(jax.random.PRNGKey(1), x)
    fwd = jax.jit(lambda m, v, x: m.apply(v, x, train=False), static_argnums=0)
    other = fwd(make_decoder("astgcn", adjacency=np.zeros_like(graph)), v, x)
    assert not np.allclose(fwd(model, v, x), other)  # the graph given is the graph used
    fitted = ET.Fitted("astgcn", jax.tree.map(lambda a: a[None], dict(v)), np.zeros((1, 22), np.float32),
                       np.ones((1, 22), np.float32), {}, np.zeros(1, int), graph)
    pred = ET.predict(fitted, x, np.array([[0, 1]]), ET.TrainConfig(batch=2))
    np.testing.assert_array_equal(pred[0], np.asarray(fwd(model, v, x)).argmax(-1))
