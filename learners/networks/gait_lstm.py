"""The thesis's gait-phase classifier: one LSTM layer (54 units) over a window of feature vectors, its last
output through a dense layer to 2 classes (softmax in the loss). (B, W, F) → (B, n_classes) logits."""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax.numpy as jnp


class GaitLSTM(nn.Module):
    units: int = 54
    n_classes: int = 2
    dtype: Any = jnp.float32  # parameter and carry dtype (float64 for gradient checks)

    @nn.compact
    def __call__(self, x):
        h = nn.RNN(nn.OptimizedLSTMCell(self.units, param_dtype=self.dtype, dtype=self.dtype))(x.astype(self.dtype))
        return nn.Dense(self.n_classes, param_dtype=self.dtype, dtype=self.dtype)(h[:, -1])
