"""Shared helper: how much worse a decoder trained on six users does on two unseen users
than on unseen repetitions of the six (the personalisation the study's MAML exploits)."""

import jax
import jax.numpy as jnp
import numpy as np
import optax

from learners.networks.decoders import make_decoder
from tasks.taskset import normalise, sample_windows, stats


def personalisation_gap(ds, seed: int = 0, steps: int = 1500, decoder: str = "attention_cnn_lstm"):
    """(MSE on unseen repetitions of six users, MSE on two unseen users), in z-scored target units.

    The decoder is trained with Adam on repetitions 1–4 of six random users (16 tasks × 1 window
    per step); evaluation uses 64 windows per task of repetition 5 of those users / all five
    repetitions of the other two.
    """
    rng = np.random.default_rng(seed)
    users = rng.permutation(np.unique(ds.user))
    train_tasks = jnp.asarray(np.flatnonzero(np.isin(ds.user, users[:6])))
    test_tasks = jnp.asarray(np.flatnonzero(np.isin(ds.user, users[6:])))
    ts = normalise(ds.tasks, *stats(ds.tasks, np.asarray(train_tasks), np.arange(4)))
    dec = make_decoder(decoder, horizon=ts.horizon // ts.target_stride, out_dim=ts.targets.shape[-1])
    params = dec.init(jax.random.PRNGKey(seed), ts.signals[0, 0, : ts.window])
    opt = optax.adam(1e-3)

    # the TaskSet is an argument of every jitted function: closing over it would embed
    # hundreds of MB as an XLA constant and make compilation crawl
    def windows(ts, key, tasks, shots, m):
        x, y = jax.vmap(lambda k, t: sample_windows(ts, k, t, shots, m))(jax.random.split(key, tasks.shape[0]), tasks)
        return x.reshape(-1, *x.shape[2:]), y.reshape(-1, *y.shape[2:])

    def loss(p, x, y):
        return jnp.mean((jax.vmap(lambda w: dec.apply(p, w))(x) - y) ** 2)

    @jax.jit
    def train_step(p, s, k, ts):
        kt, kw = jax.random.split(k)
        x, y = windows(ts, kw, jax.random.choice(kt, train_tasks, (16,)), jnp.arange(4), 1)
        u, s = opt.update(jax.grad(loss)(p, x, y), s, p)
        return optax.apply_updates(p, u), s

    # a host loop, not lax.scan: XLA copies a while-loop's large operands (the TaskSet) every iteration
    state = opt.init(params)
    for k in jax.random.split(jax.random.PRNGKey(seed + 100), steps):
        params, state = train_step(params, state, k, ts)
    evaluate = jax.jit(lambda p, ts, k, tasks, shots: loss(p, *windows(ts, k, tasks, shots, 64 // shots.shape[0])))
    reps = float(evaluate(params, ts, jax.random.PRNGKey(1), train_tasks, jnp.array([4])))
    users_ = float(evaluate(params, ts, jax.random.PRNGKey(2), test_tasks, jnp.arange(5)))
    return reps, users_
