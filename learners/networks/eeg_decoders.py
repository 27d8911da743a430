"""Motor-imagery decoders: EEGNetv4, ASTGCN and the study's CNN-LSTM (flax linen).

Each module maps a batch of standardised trials x (B, C, W) to class logits (B, n_classes), with batch norm
and dropout switched by `train` (call with `mutable=["batch_stats"]` and a "dropout" rng while training).
`make_decoder(name, n_classes, adjacency=..., **hparams)` builds one; `max_norm(name, params)` applies EEGNet's
weight constraints after an update (identity for the others). ASTGCN's electrode graph is an argument (the
montage is data: `tasks.eeg.adjacency()` for BCI IV 2a), so this module imports nothing from `tasks/`.

- `eegnet` (Lawhern et al. 2018, v4; the published sizes F1 = 8, D = 2, F2 = 16, temporal kernel 64,
  separable kernel 16, pools 4 and 8): temporal conv → BN → depthwise spatial conv (C × 1, max-norm 1) → BN →
  ELU → avg-pool 4 → dropout → separable conv (depthwise 1 × 16 + pointwise) → BN → ELU → avg-pool 8 →
  dropout → dense (max-norm 0.25).
- `astgcn` (after Guo et al. 2019, attention-based spatial-temporal GCN): a temporal filter bank per
  electrode with log-power pooling over 100 ms bins gives (B, N = 22 electrodes, T', F) band-power maps; two
  ASTGCN blocks —
  temporal attention, spatial attention, Chebyshev graph convolution (K = 3) on an adaptive adjacency (the
  montage's Gaussian-distance graph plus a learned softmax(ReLU(E₁E₂ᵀ)) term) gated by the spatial
  attention, a temporal conv, a residual and layer norm — then mean over time and a dense layer.
- `cnn_lstm` (the study): conv 40 filters, kernel 20, stride 4, ReLU, dropout 0.5, BN, max-pool 4/4; two
  LSTM layers of 30 units returning sequences, each with dropout 0.5 and BN; flatten; dense softmax.
"""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

NAMES = ("eegnet", "astgcn", "cnn_lstm")
_BN = {"momentum": 0.99, "epsilon": 1e-3}  # Keras's defaults, as the published models used


class DepthwiseSpatial(nn.Module):
    """EEGNet's depthwise (C × 1) convolution, D spatial filters per temporal filter: (B, C, W, F) →
    (B, 1, W, F·D). Written as an einsum: XLA's grouped convolution is ~40× slower on CPU for this shape."""

    d: int

    @nn.compact
    def __call__(self, x):
        c, f = x.shape[1], x.shape[3]
        k = self.param("kernel", nn.initializers.lecun_normal(in_axis=0, out_axis=2), (c, f, self.d))
        return jnp.einsum("bcwf,cfd->bwfd", x, k).reshape(x.shape[0], 1, x.shape[2], f * self.d)


class EEGNet(nn.Module):
    n_classes: int = 4
    f1: int = 8
    d: int = 2
    f2: int = 16
    kernel: int = 64
    sep_kernel: int = 16
    dropout: float = 0.5

    @nn.compact
    def __call__(self, x, train: bool = False):
        x = x[..., None]  # (B, C, W, 1): electrodes as height, time as width
        x = nn.Conv(self.f1, (1, self.kernel), padding="SAME", use_bias=False)(x)
        x = nn.BatchNorm(use_running_average=not train, **_BN)(x)
        x = DepthwiseSpatial(self.d, name="depthwise")(x)
        x = nn.elu(nn.BatchNorm(use_running_average=not train, **_BN)(x))
        x = nn.Dropout(self.dropout, deterministic=not train)(nn.avg_pool(x, (1, 4), (1, 4)))
        x = nn.Conv(self.f1 * self.d, (1, self.sep_kernel), padding="SAME", feature_group_count=self.f1 * self.d,
                    use_bias=False)(x)
        x = nn.Conv(self.f2, (1, 1), use_bias=False)(x)
        x = nn.elu(nn.BatchNorm(use_running_average=not train, **_BN)(x))
        x = nn.Dropout(self.dropout, deterministic=not train)(nn.avg_pool(x, (1, 8), (1, 8)))
        return nn.Dense(self.n_classes, name="dense")(x.reshape(x.shape[0], -1))


def _renorm(w, axes, limit):
    norm = jnp.sqrt(jnp.sum(w**2, axis=axes, keepdims=True))
    return w * jnp.minimum(1.0, limit / jnp.maximum(norm, 1e-7))


def max_norm(name: str, params):
    """EEGNet's constraints: depthwise filters ≤ 1, dense columns ≤ 0.25 (L2); other models unchanged."""
    if name != "eegnet":
        return params
    params = dict(params)
    params["depthwise"] = {"kernel": _renorm(params["depthwise"]["kernel"], (0,), 1.0)}
    params["dense"] = {**params["dense"], "kernel": _renorm(params["dense"]["kernel"], (0,), 0.25)}
    return params


class ASTGCNBlock(nn.Module):
    features: int
    cheb_k: int = 3

    @nn.compact
    def __call__(self, x, adj):
        b, n, t, f = x.shape
        # temporal attention E (B, T, T)
        u1 = self.param("u1", nn.initializers.normal(0.1), (n,))
        u2 = self.param("u2", nn.initializers.normal(0.1), (f, n))
        u3 = self.param("u3", nn.initializers.normal(0.1), (f,))
        lhs = jnp.einsum("bntf,n->btf", x, u1) @ u2  # (B, T, N)
        rhs = jnp.einsum("bntf,f->bnt", x, u3)  # (B, N, T)
        v_e = self.param("v_e", nn.initializers.normal(0.1), (t, t))
        b_e = self.param("b_e", nn.initializers.zeros, (t, t))
        e = jax.nn.softmax(v_e @ jax.nn.sigmoid(lhs @ rhs + b_e), axis=1)
        xt = jnp.einsum("bnsf,bst->bntf", x, e)
        # spatial attention S (B, N, N)
        w1 = self.param("w1", nn.initializers.normal(0.1), (t,))
        w2 = self.param("w2", nn.initializers.normal(0.1), (f, t))
        w3 = self.param("w3", nn.initializers.normal(0.1), (f,))
        lhs = jnp.einsum("bntf,t->bnf", xt, w1) @ w2  # (B, N, T)
        rhs = jnp.einsum("bntf,f->btn", xt, w3)  # (B, T, N)
        v_s = self.param("v_s", nn.initializers.normal(0.1), (n, n))
        b_s = self.param("b_s", nn.initializers.zeros, (n, n))
        s = jax.nn.softmax(v_s @ jax.nn.sigmoid(lhs @ rhs + b_s), axis=1)
        # Chebyshev polynomials of the scaled Laplacian L~ = -D^-1/2 A D^-1/2 (λ_max ≈ 2)
        dinv = 1.0 / jnp.sqrt(jnp.maximum(adj.sum(1), 1e-6))
        lap = -dinv[:, None] * adj * dinv[None]
        cheb = [jnp.eye(n), lap]
        for _ in range(2, self.cheb_k):
            cheb.append(2 * lap @ cheb[-1] - cheb[-2])
        out = 0.0
        for k, tk in enumerate(cheb):
            theta = self.param(f"theta{k}", nn.initializers.lecun_normal(), (f, self.features))
            out = out + jnp.einsum("bnm,bmtf,fo->bnto", tk[None] * s, x, theta)
        out = nn.Conv(self.features, (1, 3), padding="SAME", name="time_conv")(nn.relu(out))
        res = nn.Conv(self.features, (1, 1), name="residual")(x)
        return nn.LayerNorm()(nn.relu(out + res))


class ASTGCN(nn.Module):
    """adjacency: the montage's (C, C) electrode graph as nested tuples (hashable; `make_decoder` converts an
    array), the fixed part of the adaptive adjacency."""

    n_classes: int = 4
    filters: int = 16
    kernel: int = 25
    pool: int = 25
    features: int = 32
    embed: int = 8
    dropout: float = 0.5
    adjacency: tuple = ()

    @nn.compact
    def __call__(self, x, train: bool = False):
        n = x.shape[1]
        graph = np.asarray(self.adjacency, np.float32)
        if graph.shape != (n, n):
            raise ValueError(f"ASTGCN needs the ({n}, {n}) electrode graph of the input's {n} channels, got "
                             f"{graph.shape}: make_decoder('astgcn', adjacency=tasks.eeg.adjacency()) for BCI IV 2a")
        h = nn.Conv(self.filters, (1, self.kernel), padding="SAME", use_bias=False)(x[..., None])
        h = nn.BatchNorm(use_running_average=not train, **_BN)(h)
        b, _, w, f = h.shape
        w = w // self.pool * self.pool  # non-overlapping 100 ms bins (a reshape: reduce_window is slow on CPU)
        h = jnp.log(jnp.mean(h[:, :, :w].reshape(b, n, w // self.pool, self.pool, f) ** 2, axis=3) + 1e-6)
        e1 = self.param("e1", nn.initializers.normal(0.1), (n, self.embed))
        e2 = self.param("e2", nn.initializers.normal(0.1), (n, self.embed))
        adj = jnp.asarray(graph) + jax.nn.softmax(nn.relu(e1 @ e2.T), axis=1)
        for i in range(2):
            h = ASTGCNBlock(self.features, name=f"block{i}")(h, adj)
        h = nn.Dropout(self.dropout, deterministic=not train)(h.mean(axis=2).reshape(h.shape[0], -1))
        return nn.Dense(self.n_classes)(h)


class CNNLSTM(nn.Module):
    n_classes: int = 4
    filters: int = 40
    kernel: int = 20
    stride: int = 4
    units: int = 30
    dropout: float = 0.5
    lstm_dtype: Any = jnp.float32  # the LSTM carry's dtype (float64 for gradient checks)

    @nn.compact
    def __call__(self, x, train: bool = False):
        h = jnp.swapaxes(x, 1, 2)  # (B, W, C): time as the sequence
        h = nn.relu(nn.Conv(self.filters, (self.kernel,), strides=(self.stride,), padding="VALID")(h))
        h = nn.BatchNorm(use_running_average=not train, **_BN)(nn.Dropout(self.dropout, deterministic=not train)(h))
        h = nn.max_pool(h, (4,), (4,))
        for i in range(2):
            h = nn.RNN(nn.OptimizedLSTMCell(self.units, param_dtype=self.lstm_dtype), name=f"lstm{i}")(h)
            h = nn.Dropout(self.dropout, deterministic=not train)(h)
            h = nn.BatchNorm(use_running_average=not train, **_BN)(h)
        return nn.Dense(self.n_classes)(h.reshape(h.shape[0], -1))


def make_decoder(name: str, n_classes: int = 4, adjacency=None, **hparams) -> nn.Module:
    """One of NAMES. adjacency: the (C, C) electrode graph, required by ASTGCN and ignored by the others (so
    callers that train any decoder can always pass it)."""
    table = {"eegnet": EEGNet, "astgcn": ASTGCN, "cnn_lstm": CNNLSTM}
    if name not in table:
        raise ValueError(f"unknown EEG decoder {name!r}; choose from {', '.join(NAMES)}")
    if name == "astgcn":
        if adjacency is None:
            raise ValueError("ASTGCN needs the montage's electrode graph: make_decoder('astgcn', "
                             "adjacency=tasks.eeg.adjacency()) for BCI IV 2a")
        hparams["adjacency"] = tuple(map(tuple, np.asarray(adjacency, np.float64).tolist()))
    return table[name](n_classes=n_classes, **hparams)


def n_params(params) -> int:
    return int(sum(np.prod(p.shape) for p in jax.tree.leaves(params)))
