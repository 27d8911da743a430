"""The myoelectric study's decoders: attention CNN-LSTM and its Table I baselines.

One interface for all four: `make_decoder(name, horizon, out_dim, **hparams)`
returns a `Decoder` with `init(key, window) -> params` and
`apply(params, window, targets=None, teacher_forcing=0.0, key=None) -> (T, D)`
for one unbatched window (W, C); `vmap` over windows and tasks outside.
`make_inference_fn(decoder)(params) -> fn(window)` is what gets jitted and
exported; `make_controller_fn` returns only the last predicted position, the
exoskeleton controller's desired position. `supervised_loss` trains with
teacher forcing at a ratio that `teacher_forcing_schedule` decays.

- `attention_cnn_lstm`: three-layer 1-D CNN encoder → K feature vectors a_j;
  energy e_ij = vᵀ ReLU(W_h h_{i−1} + W_a a_j); α_i = softmax_j(e_ij);
  context ĉ_i = Σ_j α_ij a_j; an LSTM decoder whose input is [linear
  embedding of the previous output, ĉ_i] (teacher forcing with a ratio during
  training) emits T positions of dimension D.
- `bilstm`: bidirectional LSTM over the window → dense T·D (both directions run in one scan;
  `lstm="flax"` is the same function with flax's two `nn.RNN` scans).
- `cnn_bilstm`: the CNN encoder, then a bidirectional LSTM → dense T·D.
- `parallel_cnn_lstm` ("IBPA"): a CNN branch and an LSTM branch in parallel,
  concatenated → dense T·D.

The CNN encoder's convolutions are flax's `nn.Conv` (`conv="xla"`) or the same function as shifted slices
and one matrix product (`conv="patches"`, the default on a CPU; see `default_conv`); `Decoder.with_conv`
switches between them on the same parameters.

The recurrent decoders take `decimate` (f): the network reads the window as the means of consecutive blocks
of f samples ending at its last sample (`decimate_window`), so its LSTMs scan about W/f steps; the
parameters do not depend on f, and f = 1 is the full-rate network exactly.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax.linen.recurrent import DenseParams  # the parameter-only Dense that flax's LSTM cells use

from learners import kinematic_baselines


class PatchConv(nn.Module):
    """`nn.Conv(features, (k,), strides, padding="SAME")` on one sequence (W, C), as k shifted slices and one
    matrix product. Same parameters (names, shapes, init) and outputs; under `vmap` with per-task weights (MAML's
    inner loop) it is a batched matrix product where `nn.Conv` becomes a grouped convolution, which XLA's CPU
    backend runs several times slower (docs/benchmarks.md, S1 decoder latency)."""

    features: int
    kernel_size: tuple[int]
    strides: tuple[int] = (1,)

    @nn.compact
    def __call__(self, x):
        (k,), (s,) = self.kernel_size, self.strides
        kernel = self.param("kernel", nn.initializers.lecun_normal(), (k, x.shape[-1], self.features))
        bias = self.param("bias", nn.initializers.zeros, (self.features,))
        ((lo, hi),) = jax.lax.padtype_to_pads((x.shape[0],), (k,), (s,), "SAME")  # nn.Conv's own split
        xp = jnp.pad(x, ((lo, hi), (0, 0)))
        out = (xp.shape[0] - k) // s + 1
        patches = jnp.stack([xp[i : i + (out - 1) * s + 1 : s] for i in range(k)], axis=1)  # (out, k, C)
        return jnp.einsum("wkc,kcf->wf", patches, kernel) + bias


class CNNEncoder(nn.Module):
    """Three conv layers (kernel 5, ReLU), the last two with stride 2: (W, C) -> (K, features).

    conv: "xla" (flax's `nn.Conv`) or "patches" (`PatchConv`, the same function)."""

    features: int = 32
    conv: str = "xla"

    @nn.compact
    def __call__(self, x):
        for i, stride in enumerate((1, 2, 2)):  # named as nn.Conv's auto-names: Conv_0, Conv_1, Conv_2
            if self.conv == "xla":
                conv = nn.Conv(self.features, (5,), strides=(stride,), padding="SAME", name=f"Conv_{i}")
            else:
                conv = PatchConv(self.features, (5,), (stride,), name=f"Conv_{i}")
            x = nn.relu(conv(x))
        return x


class AttentionCNNLSTM(nn.Module):
    horizon: int
    out_dim: int
    features: int = 32
    hidden: int = 64
    embed: int = 16
    conv: str = "xla"  # CNNEncoder's convolutions: "xla" (nn.Conv) or "patches" (the same function)

    @nn.compact
    def __call__(self, x, targets=None, teacher_forcing=0.0, key=None):
        a = CNNEncoder(self.features, self.conv)(x)  # (K, F)
        att_a = nn.Dense(self.hidden, use_bias=False, name="att_a")(a)  # W_a a_j, (K, H)
        att_h = nn.Dense(self.hidden, name="att_h")
        att_v = nn.Dense(1, use_bias=False, name="att_v")
        embed = nn.Dense(self.embed, name="embed")
        cell = nn.OptimizedLSTMCell(self.hidden, name="decoder")
        head = nn.Dense(self.out_dim, name="head")
        carry = cell.initialize_carry(jax.random.PRNGKey(0), (self.features + self.embed,))
        use_teacher = jnp.zeros(self.horizon, bool)
        if targets is not None and key is not None:
            use_teacher = jax.random.uniform(key, (self.horizon,)) < teacher_forcing
        prev = jnp.zeros(self.out_dim, x.dtype)
        outputs = []
        # T is small and static: an unrolled loop keeps the flax module simple and is fused by XLA
        for i in range(self.horizon):
            h = carry[1]
            e = att_v(nn.relu(att_a + att_h(h)))[:, 0]  # (K,)
            alpha = jax.nn.softmax(e)
            context = alpha @ a
            carry, out = cell(carry, jnp.concatenate([embed(prev), context]))
            y = head(out)
            outputs.append(y)
            prev = jnp.where(use_teacher[i], targets[i], y) if targets is not None else y
        return jnp.stack(outputs)


class LSTMWeights(nn.Module):
    """One LSTM's weights, named as flax's `OptimizedLSTMCell` names them (its checkpoints load, its init is kept).

    Returns (w_x (C, 4H), w_h (H, 4H), b (4H,)), gates in the order i, f, g, o."""

    hidden: int

    @nn.compact
    def __call__(self, in_dim: int):
        w_x, w_h, b = [], [], []
        for gate in "ifgo":
            w_x.append(DenseParams(self.hidden, use_bias=False, name=f"i{gate}")(jnp.zeros(in_dim))[0])
            kernel, bias = DenseParams(self.hidden, kernel_init=nn.initializers.orthogonal(), name=f"h{gate}")(
                jnp.zeros(self.hidden)
            )
            w_h.append(kernel)
            b.append(bias)
        return jnp.concatenate(w_x, -1), jnp.concatenate(w_h, -1), jnp.concatenate(b)


def decimate_window(x, factor: int):
    """(W, C) -> (W // factor, C): the means of consecutive blocks of `factor` samples, the last block ending at
    the window's last sample (the oldest W mod factor samples are dropped); `factor` 1 returns x itself.

    An anti-aliasing decimator: block means are a boxcar FIR low-pass (a first-order CIC filter) sampled every
    `factor` samples, whose response is zero at every multiple of the new sampling rate fs/factor, exactly the
    frequencies that fold onto the low band (0–10 Hz at 1925 Hz / 10 = 192.5 Hz: |H| < 0.06 there, against
    > 0.99 at 10 Hz). The S1 inputs are already below ~5–10 Hz (5 Hz envelope and IMU low-pass), the
    encoders' broadband quantisation noise is what the block mean attenuates; its delay is (factor − 1) / 2
    samples (2.3 ms at factor 10, 1925 Hz)."""
    if factor == 1:
        return x
    n = x.shape[0] // factor
    if n < 1:
        raise ValueError(f"a window of {x.shape[0]} samples is shorter than decimate={factor}")
    return x[x.shape[0] - n * factor :].reshape(n, factor, x.shape[-1]).mean(axis=1)


def lstm_final_states(xs, weights, unroll: int = 1) -> list:
    """Final hidden states [(H,), ...] of independent LSTMs run side by side in one scan.

    xs [(W, C), ...] are each LSTM's input sequence and weights [(w_x (C, 4H), w_h (H, 4H), b (4H,)), ...] its
    `LSTMWeights`. A BiLSTM's two directions in one scan take half the sequential steps of two scans, each
    step plain matrix products (no batched product over the directions, which XLA would transpose at every
    step); the carry starts at zero, as flax's cells'."""

    def step(carry, x_t):
        new = []
        for (c, h), x, (w_x, w_h, b) in zip(carry, x_t, weights, strict=True):
            i, f, g, o = jnp.split(x @ w_x + h @ w_h + b, 4, axis=-1)
            c = jax.nn.sigmoid(f) * c + jax.nn.sigmoid(i) * jnp.tanh(g)
            new.append((c, jax.nn.sigmoid(o) * jnp.tanh(c)))
        return tuple(new), None

    zeros = tuple((jnp.zeros(w[1].shape[0], x.dtype),) * 2 for x, w in zip(xs, weights, strict=True))
    carry, _ = jax.lax.scan(step, zeros, tuple(xs), unroll=unroll)
    return [h for _, h in carry]


class BiLSTM(nn.Module):
    horizon: int
    out_dim: int
    hidden: int = 64
    use_cnn: bool = False
    features: int = 32
    unroll: int = 1  # LSTM steps per scan iteration (same function; fewer, larger steps for the compiler)
    lstm: str = "fused"  # "fused": both directions in one scan; "flax": flax's nn.RNN, one scan each (same function)
    conv: str = "xla"  # with use_cnn: CNNEncoder's convolutions
    decimate: int = 1  # the network reads `decimate_window(x, decimate)` (before the CNN encoder, if any)

    @nn.compact
    def __call__(self, x, targets=None, teacher_forcing=0.0, key=None):
        del targets, teacher_forcing, key
        x = decimate_window(x, self.decimate)
        if self.use_cnn:
            x = CNNEncoder(self.features, self.conv)(x)
        if self.lstm == "flax":
            rnn = nn.Bidirectional(nn.RNN(nn.OptimizedLSTMCell(self.hidden), unroll=self.unroll),
                                   nn.RNN(nn.OptimizedLSTMCell(self.hidden), unroll=self.unroll))
            h = rnn(x[None])[0]  # (W, 2H)
            feat = jnp.concatenate([h[-1, : self.hidden], h[0, self.hidden :]])
        else:
            fwd = LSTMWeights(self.hidden, name="OptimizedLSTMCell_0")(x.shape[-1])
            bwd = LSTMWeights(self.hidden, name="OptimizedLSTMCell_1")(x.shape[-1])
            # the backward LSTM reads the window reversed
            feat = jnp.concatenate(lstm_final_states([x, x[::-1]], [fwd, bwd], self.unroll))
        return nn.Dense(self.horizon * self.out_dim)(feat).reshape(self.horizon, self.out_dim)


class ParallelCNNLSTM(nn.Module):
    horizon: int
    out_dim: int
    hidden: int = 64
    features: int = 32
    unroll: int = 1
    lstm: str = "fused"  # "fused": `lstm_final_states`' scan, the final state only; "flax": flax's nn.RNN
    conv: str = "xla"  # CNNEncoder's convolutions
    decimate: int = 1  # both branches read `decimate_window(x, decimate)`

    @nn.compact
    def __call__(self, x, targets=None, teacher_forcing=0.0, key=None):
        del targets, teacher_forcing, key
        x = decimate_window(x, self.decimate)
        cnn = CNNEncoder(self.features, self.conv)(x).mean(axis=0)
        if self.lstm == "flax":
            lstm = nn.RNN(nn.OptimizedLSTMCell(self.hidden), unroll=self.unroll)(x[None])[0, -1]
        else:
            weights = LSTMWeights(self.hidden, name="OptimizedLSTMCell_0")(x.shape[-1])
            lstm = lstm_final_states([x], [weights], self.unroll)[0]
        feat = nn.relu(nn.Dense(self.hidden)(jnp.concatenate([cnn, lstm])))
        return nn.Dense(self.horizon * self.out_dim)(feat).reshape(self.horizon, self.out_dim)


_MODULES: dict[str, Callable[..., nn.Module]] = {
    "attention_cnn_lstm": AttentionCNNLSTM,
    "bilstm": BiLSTM,
    "cnn_bilstm": lambda **kw: BiLSTM(use_cnn=True, **kw),
    "parallel_cnn_lstm": ParallelCNNLSTM,
}
DECODERS = tuple(_MODULES)


@dataclasses.dataclass(frozen=True)
class Decoder:
    """A decoder network: its description (serialisable) and pure init/apply functions."""

    name: str
    horizon: int
    out_dim: int
    hparams: dict[str, Any]
    module: nn.Module
    residual: tuple[int, ...] = ()  # input channels the output is relative to (see make_decoder)
    prior: tuple = ()  # () or (kind, fit, offsets): the kinematic extrapolation the output is relative to

    def init(self, key, window) -> Any:
        """Parameters for windows shaped like `window` (W, C)."""
        return self.module.init(key, jnp.asarray(window))

    def init_seeds(self, keys, window) -> Any:
        """One parameter set per key, stacked on a leading axis: keys (S, 2) → leaves (S, ...).

        One compiled program that maps `init` over the keys one at a time (`lax.map`), the same parameters as
        `jax.vmap(init)`. Not `jit(vmap(init))`: XLA:CPU's concurrency-optimised scheduler deadlocks on batched
        QRs (flax's orthogonal LSTM init; docs/development.md, XLA notes; `benchmarks/xla_cpu_hang.py`). Not an
        un-jitted `vmap` either: that dispatches every op on its own (seconds for the attention CNN-LSTM)."""
        return _init_mapped(self.module, jnp.asarray(keys), jnp.asarray(window))

    def apply(self, params, window, targets=None, teacher_forcing: float = 0.0, key=None):
        """Future positions (T, D) for one window (W, C); targets (T, D) enable teacher forcing."""
        if not self.residual:
            return self.module.apply(params, window, targets, teacher_forcing, key)
        base = self.base(window)  # (T, D): the network predicts the change from it
        targets = None if targets is None else targets - base
        return self.module.apply(params, window, targets, teacher_forcing, key) + base

    def base(self, window):
        """What a residual decoder's output is relative to, (T, D): the last reading of the `residual` channels,
        or their extrapolation by `prior`."""
        ch = jnp.asarray(self.residual)
        if not self.prior:
            return jnp.broadcast_to(window[-1, ch], (self.horizon, len(self.residual)))
        kind, fit, offsets = self.prior
        w = jnp.asarray(kinematic_baselines.weights(kind, offsets, fit))
        return w @ window[-fit:, ch]

    def describe(self) -> dict[str, Any]:
        """JSON description that `make_decoder(**desc)` rebuilds."""
        extra = {"residual": list(self.residual)} if self.residual else {}
        if self.prior:
            extra["prior"] = [self.prior[0], self.prior[1], list(self.prior[2])]
        return {"name": self.name, "horizon": self.horizon, "out_dim": self.out_dim, **self.hparams, **extra}

    def with_conv(self, conv: str) -> Decoder:
        """The same function and parameter tree with the CNN encoder's convolutions as `conv` (no-op without one).

        Pick per use: "patches" pays off where each example has its own weights (MAML's vmapped tasks), nn.Conv
        ("xla") where one set of weights runs over a batch (conventional training, bulk inference; see
        `pooled_conv` for several seeds' weights vmapped together)."""
        if self.name not in CONVOLUTIONAL or self.hparams.get("conv", "xla") == conv:
            return self
        return make_decoder(self.name, self.horizon, self.out_dim, residual=self.residual, prior=self.prior,
                            **(self.hparams | {"conv": conv}))


@functools.partial(jax.jit, static_argnums=0)
def _init_mapped(module: nn.Module, keys, window):
    return jax.lax.map(lambda k: module.init(k, window), keys)


RECURRENT = ("bilstm", "cnn_bilstm", "parallel_cnn_lstm")  # decoders with `unroll`, `lstm` and `decimate`
CONVOLUTIONAL = ("attention_cnn_lstm", "cnn_bilstm", "parallel_cnn_lstm")  # decoders with a `conv` hyper-parameter
LSTM_IMPLS = ("fused", "flax")
CONV_IMPLS = ("xla", "patches")


def default_conv() -> str:
    """The CNN encoder's `conv` when none is given: "patches" on a CPU, "xla" (flax's nn.Conv) elsewhere.

    Measured with `benchmarks/maml_speed.py --conv xla,patches` (docs/benchmarks.md, MAML outer epoch): on the 2-core
    CPU the patch product made the attention CNN-LSTM's vmapped MAML epoch several times faster; untimed on a GPU.
    """
    return "patches" if jax.default_backend() == "cpu" else "xla"


def pooled_conv(weight_sets: int) -> str:
    """`conv` for conventional (pooled) training of `weight_sets` parameter sets vmapped together (seeds): the
    backend's `default_conv()`. On the 2-core CPU the patch product trained the main job's pooled model (1 seed,
    100 epochs, the training time `exolab personalize` prints) in 37 s, nn.Conv in 1123 s."""
    del weight_sets
    return default_conv()


def default_unroll() -> int:
    """The recurrent decoders' `unroll` when none is given: 8 on a GPU, 1 elsewhere.

    Measured with `benchmarks/maml_speed.py --full --table1 --decoders bilstm --unroll 1,8` (docs/benchmarks.md, Table I
    configurations): on one H200 unroll 8 made a BiLSTM MAML epoch 1.4–1.8× faster (~1.7× longer compile); on the
    2-core CPU it was slower.
    """
    return 8 if jax.default_backend() == "gpu" else 1  # "gpu" for CUDA and ROCm alike


# The recurrent decoders' `decimate` when none is given (recorded in hparams when not 1). Measured with
# `benchmarks/decimation_losses.py` (docs/s1_personalisation.md, decimated recurrent decoders): at 10 the Bi-LSTM's
# and CNN-Bi-LSTM's MAML losses stayed within seed noise; the parallel CNN-LSTM's rose 1.3 % (consistent over
# the test tasks), so it keeps the full rate.
DEFAULT_DECIMATE: dict[str, int] = {"bilstm": 10, "cnn_bilstm": 10}


def make_decoder(name: str, horizon: int, out_dim: int, residual=(), prior=(), **hparams) -> Decoder:
    """Build decoder `name` (one of DECODERS) predicting `horizon` future samples of `out_dim` values.

    A recurrent decoder given no `unroll` gets `default_unroll()` (recorded in its hparams when not 1), a
    convolutional one given no `conv` gets `default_conv()` (recorded when not "xla"). `residual`: out_dim
    input channels that measure the predicted quantity (in the targets' units); the network then predicts the
    change from their last value in the window, or with `prior` = (kind, fit, offsets) from their extrapolation
    (`learners.kinematic_baselines.weights`: "velocity" or "acceleration" through the last `fit` samples, to the
    horizon's `offsets` samples ahead), and the decoder adds it back."""
    residual = tuple(int(c) for c in residual)
    if residual and len(residual) != out_dim:
        raise ValueError(f"residual needs one input channel per output ({out_dim}), got {residual}")
    if prior:
        if not residual:
            raise ValueError("a prior needs the residual channels it extrapolates")
        kind, fit, offsets = prior
        prior = (str(kind), int(fit), tuple(int(o) for o in offsets))
        if len(prior[2]) != horizon:
            raise ValueError(f"prior offsets must give the {horizon} target positions, got {prior[2]}")
        kinematic_baselines.weights(*prior[:1], prior[2], prior[1])  # refuses an unknown kind or a short fit
    prior = tuple(prior)
    if name not in _MODULES:
        raise ValueError(f"unknown decoder {name!r}; choose one of {', '.join(DECODERS)}")
    if hparams.get("lstm", "fused") not in LSTM_IMPLS:
        raise ValueError(f"unknown lstm {hparams['lstm']!r} for {name}; choose one of {', '.join(LSTM_IMPLS)}")
    if hparams.get("conv", "xla") not in CONV_IMPLS:
        raise ValueError(f"unknown conv {hparams['conv']!r} for {name}; choose one of {', '.join(CONV_IMPLS)}")
    if "decimate" in hparams:
        if name not in RECURRENT:
            raise ValueError(f"decimate is a hyper-parameter of the recurrent decoders ({', '.join(RECURRENT)}), "
                             f"not of {name}")
        if int(hparams["decimate"]) != hparams["decimate"] or hparams["decimate"] < 1:
            raise ValueError(f"decimate must be a positive integer, got {hparams['decimate']!r}")
        hparams["decimate"] = int(hparams["decimate"])
    elif DEFAULT_DECIMATE.get(name, 1) != 1:
        hparams["decimate"] = DEFAULT_DECIMATE[name]
    if name in RECURRENT and "unroll" not in hparams and (unroll := default_unroll()) != 1:
        hparams["unroll"] = unroll
    if name in CONVOLUTIONAL and "conv" not in hparams and (conv := default_conv()) != "xla":
        hparams["conv"] = conv
    return Decoder(name, horizon, out_dim, dict(hparams), _MODULES[name](horizon=horizon, out_dim=out_dim, **hparams),
                   residual, prior)


def make_inference_fn(decoder: Decoder):
    """params -> fn(window (W, C)) -> (T, D); the function to jit and export."""

    def make(params):
        return lambda window: decoder.apply(params, window)

    return make


def make_controller_fn(decoder: Decoder):
    """params -> fn(window (W, C)) -> (D,): the last of the T predicted positions, the controller's set-point."""

    def make(params):
        return lambda window: decoder.apply(params, window)[-1]

    return make


def teacher_forcing_schedule(steps: int, start: float = 1.0, end: float = 0.0) -> optax.Schedule:
    """Ratio of decoder steps fed the true previous position, decaying linearly from start to end over steps."""
    return optax.linear_schedule(start, end, steps)


def supervised_loss(decoder: Decoder, params, x, y, key, teacher_forcing: float = 0.0):
    """MSE of a batch x (B, W, C) against y (B, T, D), each window with its own teacher-forcing draw."""
    keys = jax.random.split(key, x.shape[0])
    pred = jax.vmap(lambda w, t, k: decoder.apply(params, w, t, teacher_forcing, k))(x, y, keys)
    return jnp.mean((pred - y) ** 2)
