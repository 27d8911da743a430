"""Decoders: shapes, jitted vmap over tasks, and each fits a small synthetic task with plain Adam."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from learners.networks.decoders import (
    DECODERS,
    make_controller_fn,
    make_decoder,
    make_inference_fn,
    supervised_loss,
    teacher_forcing_schedule,
)

W, C, T, D = 40, 6, 5, 3


def _sine_task(key, n):
    """Windows of phase-shifted sines; targets = the next T samples of the first D channels."""
    k1, k2 = jax.random.split(key)
    phase = jax.random.uniform(k1, (n, 1, 1), maxval=2 * jnp.pi)
    freq = jax.random.uniform(k2, (n, 1, 1), minval=0.05, maxval=0.15)
    t = jnp.arange(W + T)[None, :, None]
    sig = jnp.sin(freq * t * (1 + jnp.arange(C)[None, None, :] * 0.2) + phase)
    return sig[:, :W], sig[:, W:, :D]


@pytest.mark.parametrize("name", DECODERS)
def test_shapes_under_vmap_over_tasks(name):
    dec = make_decoder(name, horizon=T, out_dim=D)
    params = dec.init(jax.random.PRNGKey(0), jnp.zeros((W, C)))
    x = jnp.zeros((4, 7, W, C))  # tasks × windows
    y = jax.jit(jax.vmap(jax.vmap(make_inference_fn(dec)(params))))(x)
    assert y.shape == (4, 7, T, D) and np.all(np.isfinite(np.asarray(y)))
    assert make_decoder(**dec.describe()).describe() == dec.describe()


@pytest.mark.parametrize("name", DECODERS)
def test_adam_fits_a_synthetic_task_well_below_the_mean(name):
    dec = make_decoder(name, horizon=T, out_dim=D)
    x, y = _sine_task(jax.random.PRNGKey(1), 256)
    params = dec.init(jax.random.PRNGKey(0), x[0])
    opt = optax.adam(3e-3)

    def loss(p, xb, yb, key):
        keys = jax.random.split(key, xb.shape[0])
        pred = jax.vmap(lambda a, b, k: dec.apply(p, a, b, 0.5, k))(xb, yb, keys)
        return jnp.mean((pred - yb) ** 2)

    @jax.jit
    def train(params, key):
        def step(carry, k):
            p, s = carry
            idx = jax.random.choice(k, 256, (64,), replace=False)
            g = jax.grad(loss)(p, x[idx], y[idx], k)
            u, s = opt.update(g, s, p)
            return (optax.apply_updates(p, u), s), None

        return jax.lax.scan(step, (params, opt.init(params)), jax.random.split(key, 300))[0][0]

    params = train(params, jax.random.PRNGKey(2))
    xt, yt = _sine_task(jax.random.PRNGKey(9), 128)
    pred = jax.vmap(make_inference_fn(dec)(params))(xt)
    mse = float(jnp.mean((pred - yt) ** 2))
    baseline = float(jnp.mean((yt - yt.mean(axis=(0, 1))) ** 2))
    assert mse < 0.2 * baseline, f"{name}: test MSE {mse:.4f} vs predicting the mean {baseline:.4f}"


def test_unknown_lstm_implementation_is_rejected():
    with pytest.raises(ValueError, match="unknown lstm 'cudnn'.*fused, flax"):
        make_decoder("bilstm", T, D, lstm="cudnn")


def test_init_seeds_gives_each_keys_own_init():
    """The Bi-LSTM: its orthogonal recurrent init is the QR that `jit(vmap(init))` deadlocks on (docs/development.md,
    XLA notes)."""
    dec = make_decoder("bilstm", horizon=5, out_dim=3)
    x = np.zeros((40, 6), np.float32)
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    stacked = dec.init_seeds(keys, x)
    for i in (0, 2):
        for a, b in zip(jax.tree.leaves(stacked), jax.tree.leaves(dec.init(keys[i], x)), strict=True):
            np.testing.assert_array_equal(a[i], b)
    leaves = jax.tree.leaves(stacked)
    assert all(leaf.shape[0] == 3 for leaf in leaves) and any(not np.array_equal(a[0], a[1]) for a in leaves)


def test_unknown_decoder_is_rejected():
    with pytest.raises(ValueError, match="choose one of"):
        make_decoder("transformer", 5, 3)


def test_teacher_forcing_feeds_true_positions_and_controller_takes_the_last():
    dec = make_decoder("attention_cnn_lstm", horizon=4, out_dim=3)
    x = jax.random.normal(jax.random.PRNGKey(0), (32, 6))
    y = jax.random.normal(jax.random.PRNGKey(1), (4, 3)) * 5
    p = dec.init(jax.random.PRNGKey(2), x)
    free = dec.apply(p, x)
    forced = dec.apply(p, x, y, 1.0, jax.random.PRNGKey(3))
    np.testing.assert_allclose(forced[0], free[0], rtol=1e-6)  # the first step never sees a target
    assert not np.allclose(forced[1:], free[1:])
    np.testing.assert_allclose(dec.apply(p, x, y, 0.0, jax.random.PRNGKey(3)), free, rtol=1e-6)
    np.testing.assert_allclose(make_controller_fn(dec)(p)(x), free[-1], rtol=1e-6)
    sched = teacher_forcing_schedule(100)
    assert float(sched(0)) == 1.0 and float(sched(50)) == pytest.approx(0.5) and float(sched(100)) == 0.0
    xs, ys = jnp.stack([x] * 2), jnp.stack([y] * 2)
    assert float(supervised_loss(dec, p, xs, ys, jax.random.PRNGKey(4), 1.0)) != pytest.approx(
        float(supervised_loss(dec, p, xs, ys, jax.random.PRNGKey(4), 0.0)))


@pytest.mark.parametrize("name", ["bilstm", "parallel_cnn_lstm"])
def test_fused_lstm_scan_matches_flax_rnn_modules(name):
    """Both directions in one scan (the BiLSTM) and the final state only: flax's parameters (same tree, same
    initial values), flax's outputs and gradients."""
    x, y = _sine_task(jax.random.PRNGKey(5), 2)
    dec, reference = make_decoder(name, horizon=T, out_dim=D), make_decoder(name, horizon=T, out_dim=D, lstm="flax")
    params = dec.init(jax.random.PRNGKey(0), x[0])
    ref_params = reference.init(jax.random.PRNGKey(0), x[0])
    assert jax.tree.structure(params) == jax.tree.structure(ref_params)
    for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(ref_params), strict=True):
        np.testing.assert_array_equal(a, b)
    losses = [lambda p: jnp.mean((jax.vmap(lambda w: dec.apply(p, w))(x) - y) ** 2),
              lambda p: jnp.mean((jax.vmap(lambda w: reference.apply(p, w))(x) - y) ** 2)]
    (l_new, g_new), (l_ref, g_ref) = [jax.jit(jax.value_and_grad(f))(params) for f in losses]
    np.testing.assert_allclose(l_new, l_ref, rtol=1e-5)
    for a, b in zip(jax.tree.leaves(g_new), jax.tree.leaves(g_ref), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("name", ["attention_cnn_lstm", "cnn_bilstm", "parallel_cnn_lstm"])
def test_patch_convolutions_are_flax_convolutions(name):
    """conv="patches" (shifted slices and a matrix product) is nn.Conv (`with_conv("xla")`) with SAME padding and
    stride 2: the same parameters, outputs and gradients, also vmapped over per-task weights as MAML's inner loop
    runs it; W = 42: the first strided layer pads 1 + 2 samples, the second 2 + 2."""
    x = jax.random.normal(jax.random.PRNGKey(4), (2, 3, 42, C))  # tasks × windows
    y = jax.random.normal(jax.random.PRNGKey(6), (2, 3, T, D))
    dec = make_decoder(name, horizon=T, out_dim=D, conv="patches")
    reference = dec.with_conv("xla")  # the same parameters run by nn.Conv
    assert reference.module.conv == "xla" and reference.with_conv("patches").module.conv == "patches"
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    params, ref_params = (jax.vmap(lambda k, d=d: d.init(k, x[0, 0]))(keys) for d in (dec, reference))
    assert jax.tree.structure(params) == jax.tree.structure(ref_params)
    for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(ref_params), strict=True):
        np.testing.assert_array_equal(a, b)

    def loss(d):
        per_task = lambda p, xs, ys: jnp.mean((jax.vmap(lambda w: d.apply(p, w))(xs) - ys) ** 2)  # noqa: E731
        return jax.jit(jax.value_and_grad(lambda p: jnp.sum(jax.vmap(per_task)(p, x, y))))

    (l_new, g_new), (l_ref, g_ref) = loss(dec)(params), loss(reference)(params)
    np.testing.assert_allclose(l_new, l_ref, rtol=1e-5)
    for a, b in zip(jax.tree.leaves(g_new), jax.tree.leaves(g_ref), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("name", ["bilstm", "cnn_bilstm", "parallel_cnn_lstm"])
def test_unrolled_lstm_is_the_same_function(name):
    """`unroll` only regroups the recurrent scan: same parameters, same outputs and gradients (W = 40 is not
    a multiple of 3, so the remainder steps are covered too; 3 keeps the unrolled program quick to compile)."""
    x, y = _sine_task(jax.random.PRNGKey(3), 2)
    outs = []
    for unroll in (1, 3):
        dec = make_decoder(name, horizon=T, out_dim=D, unroll=unroll)
        params = make_decoder(name, horizon=T, out_dim=D).init(jax.random.PRNGKey(0), x[0])
        loss = lambda p, dec=dec: jnp.mean((jax.vmap(lambda w: dec.apply(p, w))(x) - y) ** 2)  # noqa: E731
        outs.append(jax.jit(jax.value_and_grad(loss))(params))
    (l1, g1), (l3, g3) = outs
    np.testing.assert_allclose(l3, l1, rtol=1e-5)
    for a, b in zip(jax.tree.leaves(g3), jax.tree.leaves(g1), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)


def test_recurrent_decoders_take_the_backend_default_unroll(monkeypatch):
    """No `unroll` given: 1 on the CPU (hparams untouched), 8 where the backend is a GPU; an explicit one wins."""
    from learners.networks import decoders

    assert make_decoder("bilstm", T, D).module.unroll == 1 and "unroll" not in make_decoder("bilstm", T, D).hparams
    monkeypatch.setattr(decoders.jax, "default_backend", lambda: "gpu")
    assert decoders.default_unroll() == 8
    for name in decoders.RECURRENT:
        dec = make_decoder(name, T, D)
        assert dec.module.unroll == 8 and dec.describe()["unroll"] == 8
    assert make_decoder("bilstm", T, D, unroll=2).module.unroll == 2
    assert "unroll" not in make_decoder("attention_cnn_lstm", T, D).hparams


def test_convolutional_decoders_take_the_backend_default_conv(monkeypatch):
    """No `conv` given: "patches" on the CPU (recorded in the hparams), flax's nn.Conv on a GPU; unknown is an error."""
    from learners.networks import decoders

    for name in decoders.CONVOLUTIONAL:
        assert make_decoder(name, T, D).describe()["conv"] == "patches"
    bilstm = make_decoder("bilstm", T, D)
    assert "conv" not in bilstm.hparams and bilstm.with_conv("xla") is bilstm
    monkeypatch.setattr(decoders.jax, "default_backend", lambda: "gpu")
    for name in decoders.CONVOLUTIONAL:
        dec = make_decoder(name, T, D)
        assert "conv" not in dec.hparams and dec.module.conv == "xla"
    assert make_decoder("attention_cnn_lstm", T, D, conv="patches").module.conv == "patches"
    with pytest.raises(ValueError, match="unknown conv 'fft'"):
        make_decoder("attention_cnn_lstm", T, D, conv="fft")
    with pytest.raises(ValueError, match="unknown conv 'fft'"):
        make_decoder("cnn_bilstm", T, D).with_conv("fft")


def test_pooled_training_uses_the_backend_default_conv(monkeypatch):
    from learners.networks import decoders

    assert decoders.pooled_conv(1) == decoders.pooled_conv(2) == decoders.pooled_conv(5) == "patches"
    monkeypatch.setattr(decoders.jax, "default_backend", lambda: "gpu")
    assert decoders.pooled_conv(1) == decoders.pooled_conv(5) == "xla"


def test_a_residual_decoder_predicts_the_change_from_the_last_reading_of_its_channels():
    plain = make_decoder("attention_cnn_lstm", horizon=3, out_dim=2, conv="xla")
    res = make_decoder(**(plain.describe() | {"residual": [4, 1]}))
    assert res.describe()["residual"] == [4, 1] and res.with_conv("patches").residual == (4, 1)
    x = jax.random.normal(jax.random.PRNGKey(0), (32, 6))
    params = plain.init(jax.random.PRNGKey(1), x)
    np.testing.assert_allclose(res.apply(params, x), plain.apply(params, x) + x[-1, jnp.array([4, 1])], atol=1e-6)
    y = jnp.ones((3, 2))  # teacher forcing feeds the changes the network predicts
    k = jax.random.PRNGKey(2)
    np.testing.assert_allclose(res.apply(params, x, y, 1.0, k),
                               plain.apply(params, x, y - x[-1, jnp.array([4, 1])], 1.0, k) + x[-1, jnp.array([4, 1])],
                               atol=1e-6)
    with pytest.raises(ValueError, match="one input channel per output"):
        make_decoder("bilstm", horizon=3, out_dim=2, residual=[0])


def test_a_decoder_with_a_velocity_prior_predicts_the_correction_to_the_extrapolation():
    from learners import kinematic_baselines as KB

    plain = make_decoder("bilstm", horizon=2, out_dim=1)
    dec = make_decoder(**(plain.describe() | {"residual": [2], "prior": ["velocity", 8, [3, 6]]}))
    assert make_decoder(**dec.describe()).prior == ("velocity", 8, (3, 6))
    x = jnp.tile(jnp.arange(20.0)[:, None], (1, 3))  # a ramp: the extrapolation alone is exact
    params = plain.init(jax.random.PRNGKey(0), x)
    np.testing.assert_allclose(dec.base(x)[:, 0], [22.0, 25.0], rtol=1e-5)
    np.testing.assert_allclose(dec.apply(params, x), plain.apply(params, x) + KB.weights("velocity", [3, 6], 8) @ x[
        -8:, 2:], rtol=1e-5)
    with pytest.raises(ValueError, match="target positions"):
        make_decoder("bilstm", horizon=2, out_dim=1, residual=[2], prior=["velocity", 8, [3]])
    with pytest.raises(ValueError, match="needs the residual channels"):
        make_decoder("bilstm", horizon=2, out_dim=1, prior=["velocity", 8, [3, 6]])


def _scan_lengths(dec, params, x):
    """The `length` of every lax.scan in the decoder's program for one window x."""
    jaxpr = jax.make_jaxpr(lambda p, w: dec.apply(p, w))(params, x)
    out = []

    def walk(j):
        for eqn in j.eqns:
            if eqn.primitive.name == "scan":
                out.append(eqn.params["length"])
            for v in eqn.params.values():
                for sub in v if isinstance(v, (list, tuple)) else (v,):
                    if hasattr(sub, "jaxpr"):
                        walk(sub.jaxpr if hasattr(sub.jaxpr, "eqns") else sub.jaxpr.jaxpr)

    walk(jaxpr.jaxpr)
    return out


def test_decimate_window_takes_block_means_ending_at_the_last_sample():
    from learners.networks.decoders import decimate_window

    x = jnp.arange(23.0)[:, None] * jnp.array([1.0, -2.0])  # 23 = 4 blocks of 5 + 3 dropped at the oldest end
    y = decimate_window(x, 5)
    np.testing.assert_allclose(y[:, 0], [5.0, 10.0, 15.0, 20.0])  # means of 3..7, 8..12, 13..17, 18..22
    np.testing.assert_allclose(y[:, 1], -2 * y[:, 0])
    assert decimate_window(x, 1) is x
    with pytest.raises(ValueError, match="shorter than decimate"):
        decimate_window(x, 24)


@pytest.mark.parametrize("name,steps", [("bilstm", 10), ("cnn_bilstm", 3), ("parallel_cnn_lstm", 10)])
def test_decimated_recurrent_decoders_scan_fewer_steps_with_the_same_parameters(name, steps):
    """decimate 4 on W = 40: the LSTMs scan 10 steps (the CNN-BiLSTM's CNN then halves it twice: 10 → 5 → 3), not
    40 (10); shapes under vmap over tasks and windows, the description round trip, and the same parameter tree."""
    full, dec = make_decoder(name, T, D, decimate=1), make_decoder(name, T, D, decimate=4)
    x = jax.random.normal(jax.random.PRNGKey(0), (W, C))
    params = dec.init(jax.random.PRNGKey(1), x)
    ref = full.init(jax.random.PRNGKey(1), x)
    assert jax.tree.structure(params) == jax.tree.structure(ref)
    for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(ref), strict=True):
        np.testing.assert_array_equal(a, b)
    assert _scan_lengths(dec, params, x) == [steps]
    assert _scan_lengths(full, params, x) == [W if name != "cnn_bilstm" else W // 4]
    y = jax.jit(jax.vmap(jax.vmap(make_inference_fn(dec)(params))))(jnp.zeros((2, 3, W, C)))
    assert y.shape == (2, 3, T, D) and np.all(np.isfinite(np.asarray(y)))
    assert dec.describe()["decimate"] == 4 and make_decoder(**dec.describe()).describe() == dec.describe()
    assert dec.with_conv("xla").module.decimate == 4
    # the decimated network is the full-rate one on the decimated window (here W = 40 = 10 blocks of 4)
    np.testing.assert_allclose(dec.apply(params, x), full.apply(params, x.reshape(10, 4, C).mean(1)), rtol=1e-5,
                               atol=1e-6)


@pytest.mark.parametrize("name", ["bilstm", "cnn_bilstm", "parallel_cnn_lstm"])
def test_decimate_one_is_the_full_rate_network_exactly(name):
    """decimate=1 against the module as it was before the option (its field left at the class default)."""
    from learners.networks import decoders

    x, _ = _sine_task(jax.random.PRNGKey(3), 2)
    one = make_decoder(name, T, D, decimate=1)
    kw = {"use_cnn": True} if name == "cnn_bilstm" else {}
    module = {"cnn_bilstm": decoders.BiLSTM}.get(name, decoders._MODULES[name])(horizon=T, out_dim=D,
                                                                                   conv=one.module.conv, **kw)
    assert module.decimate == 1 and one.describe()["decimate"] == 1
    params = one.init(jax.random.PRNGKey(0), x[0])
    np.testing.assert_array_equal(jax.jit(jax.vmap(lambda w: one.apply(params, w)))(x),
                                  jax.jit(jax.vmap(lambda w: module.apply(params, w)))(x))
    assert str(jax.make_jaxpr(lambda w: one.apply(params, w))(x[0])) == str(
        jax.make_jaxpr(lambda w: module.apply(params, w))(x[0]))


def test_decimate_is_checked_and_only_for_the_recurrent_decoders():
    with pytest.raises(ValueError, match="positive integer"):
        make_decoder("bilstm", T, D, decimate=0)
    with pytest.raises(ValueError, match="positive integer"):
        make_decoder("bilstm", T, D, decimate=2.5)
    with pytest.raises(ValueError, match="recurrent decoders"):
        make_decoder("attention_cnn_lstm", T, D, decimate=10)


def test_a_decimated_decoder_exports_and_its_description_rebuilds_it(tmp_path):
    from learners import export

    dec = make_decoder("cnn_bilstm", T, D, residual=[0, 1, 2], decimate=5)
    x = np.asarray(jax.random.normal(jax.random.PRNGKey(2), (3, W, C)), np.float32)
    params = dec.init(jax.random.PRNGKey(0), x[0])
    export.save(tmp_path / "dec", make_inference_fn(dec)(params), x[0], {"network": dec.describe()})
    loaded = export.load(tmp_path / "dec")
    expected = np.asarray(jax.vmap(make_inference_fn(dec)(params))(x))
    np.testing.assert_allclose(loaded(x), expected, rtol=1e-5, atol=1e-6)
    rebuilt = make_decoder(**loaded.manifest["network"])
    assert rebuilt.module.decimate == 5 and rebuilt.residual == (0, 1, 2)
    np.testing.assert_allclose(np.asarray(jax.vmap(make_inference_fn(rebuilt)(params))(x)), expected, rtol=1e-6)


def test_a_recurrent_decoder_given_no_decimate_takes_the_default_and_records_it(monkeypatch):
    from learners.networks import decoders

    assert decoders.DEFAULT_DECIMATE == {"bilstm": 10, "cnn_bilstm": 10}  # measured: docs/s1_personalisation.md
    assert "decimate" not in make_decoder("parallel_cnn_lstm", T, D).hparams
    monkeypatch.setattr(decoders, "DEFAULT_DECIMATE", {"bilstm": 10})
    dec = make_decoder("bilstm", T, D)
    assert dec.module.decimate == 10 and dec.describe()["decimate"] == 10
    assert make_decoder("bilstm", T, D, decimate=1).module.decimate == 1  # an explicit factor wins
    assert "decimate" not in make_decoder("cnn_bilstm", T, D).hparams
    assert "decimate" not in make_decoder("attention_cnn_lstm", T, D).hparams
