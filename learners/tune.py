"""Gradient-based tuning of controller parameters through a differentiable rollout.

`tune(objective, params0, conditions, config)` minimises `objective(params, condition) -> (loss, aux)`
with an optax optimiser. `params` is any pytree (constrain it inside the objective, e.g. M = softplus(raw));
`conditions` is a pytree whose leaves share a leading axis C (users, payloads, reference motions) and is
`vmap`ped. Two ways to use the batch:

- shared (default): one parameter set minimises the mean loss over the C conditions — this is also how
  parameters that are *functions* of a condition (M(m_p) = softplus(a + b·m_p)) are tuned;
- per_condition: C independent tunings, one program (the tuning itself is `vmap`ped).

Gradients in forward mode (`jax.jacfwd`, right for a handful of parameters and for MJX rollouts whose
constraint solver runs a while-loop, which reverse mode cannot differentiate) or reverse mode.

Stability guard: `aux["diverged"]` (optional, () bool) or a non-finite loss or gradient marks a rollout as
diverged. A step that lands on such parameters is rejected — the previous parameters and optimiser state
are kept, the step scale is halved — and reported in the history. Initial parameters that diverge are an
error.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import optax
from flax import struct

Objective = Callable[[object, object], tuple[jax.Array, dict]]


@dataclasses.dataclass(frozen=True)
class TuneConfig:
    steps: int = 100
    lr: float = 0.05  # Adam's learning rate when no optimiser is given
    mode: str = "forward"  # "forward" (jax.jacfwd) or "reverse" (jax.grad)
    per_condition: bool = False
    chunk: int = 10  # optimiser steps between progress reports

    def __post_init__(self):
        if self.mode not in ("forward", "reverse"):
            raise ValueError(f"mode must be 'forward' or 'reverse', got {self.mode!r}")
        if self.steps < 1 or self.chunk < 1:
            raise ValueError(f"steps ({self.steps}) and chunk ({self.chunk}) must be ≥ 1")


@struct.dataclass
class TuneState:
    params: object
    opt_state: object
    loss: jax.Array  # () at `params`
    aux: dict  # the objective's aux at `params`
    grad: object  # like params
    scale: jax.Array  # () step scale, halved at each rejected step


@struct.dataclass
class TuneResult:
    """params: tuned (leading axis C when per_condition). history: loss (steps,) at the parameters after
    each step (the rejected candidate's loss where rejected), accepted (steps,) bool, scale (steps,).
    initial_loss: () or (C,). aux: the objective's aux at the tuned parameters."""

    params: object
    history: dict
    initial_loss: jax.Array
    aux: dict

    @property
    def rejected_steps(self) -> jax.Array:
        """Number of rejected (diverged) steps, () or (C,)."""
        return jnp.sum(~self.history["accepted"], axis=-1)


def _batched(objective: Objective, per_condition: bool) -> Objective:
    """The objective the optimiser sees: one condition, or the mean over all conditions."""
    if per_condition:
        return objective

    def mean(params, conditions):
        loss, aux = jax.vmap(objective, in_axes=(None, 0))(params, conditions)
        div = aux.get("diverged", jnp.zeros_like(loss, bool))
        return jnp.mean(loss), {**aux, "diverged": jnp.any(div)}

    return mean


def _value_and_grad(f: Objective, mode: str):
    """(params, cond) -> (loss, aux, grad) in forward or reverse mode."""
    if mode == "forward":

        def loss_twice(params, cond):
            loss, aux = f(params, cond)
            return loss, (loss, aux)

        def vg(params, cond):
            grad, (loss, aux) = jax.jacfwd(loss_twice, has_aux=True)(params, cond)
            return loss, aux, grad

        return vg

    def vg_rev(params, cond):
        (loss, aux), grad = jax.value_and_grad(f, has_aux=True)(params, cond)
        return loss, aux, grad

    return vg_rev


def _ok(loss, aux, grad) -> jax.Array:
    finite = jnp.isfinite(loss) & jnp.all(jnp.stack([jnp.all(jnp.isfinite(g)) for g in jax.tree.leaves(grad)]))
    return finite & ~aux.get("diverged", jnp.zeros((), bool))


def make_tuner(objective: Objective, config: TuneConfig, optimizer: optax.GradientTransformation | None = None):
    """(evaluate, init, propose, accept), each unbatched over conditions (`tune` vmaps them when
    per_condition) and meant to be jitted separately, so the expensive rollout gradient `evaluate(params,
    cond) -> (loss, aux, grad)` compiles once and serves the start point and every step:
    init(params0, loss, aux, grad) -> (TuneState, ok); propose(state) -> (candidate, its optimiser state);
    accept(state, cand, opt_state, loss, aux, grad) -> (new state, history entry)."""
    opt = optimizer or optax.adam(config.lr)
    evaluate = _value_and_grad(_batched(objective, config.per_condition), config.mode)

    def init(params0, loss, aux, grad):
        state = TuneState(params0, opt.init(params0), loss, aux, grad, jnp.ones((), jnp.float32))
        return state, _ok(loss, aux, grad)

    def propose(state: TuneState):
        updates, opt_state = opt.update(state.grad, state.opt_state, state.params)
        return optax.apply_updates(state.params, jax.tree.map(lambda u: state.scale * u, updates)), opt_state

    def accept(state: TuneState, cand, opt_state, loss, aux, grad):
        ok = _ok(loss, aux, grad)

        def pick(new, old):
            return jax.tree.map(lambda a, b: jnp.where(ok, a, b), new, old)

        new = TuneState(pick(cand, state.params), pick(opt_state, state.opt_state), jnp.where(ok, loss, state.loss),
                        pick(aux, state.aux), pick(grad, state.grad), jnp.where(ok, state.scale, 0.5 * state.scale))
        return new, {"loss": loss, "accepted": ok, "scale": new.scale}

    return evaluate, init, propose, accept


def tune(objective: Objective, params0, conditions, config: TuneConfig = TuneConfig(),
         optimizer: optax.GradientTransformation | None = None, progress=None) -> TuneResult:
    """Tune `params0` on `conditions` (pytree, leading axis C). `progress(steps_done, loss)` is called
    every `config.chunk` steps. Raises ValueError when the initial parameters' rollout diverges."""
    n_cond = {x.shape[0] for x in jax.tree.leaves(conditions)}
    if len(n_cond) != 1:
        raise ValueError(f"every leaf of conditions needs the same leading (condition) axis, got sizes {n_cond}")
    evaluate, init, propose, accept = make_tuner(objective, config, optimizer)
    params0 = jax.tree.map(lambda x: jnp.array(x, dtype=jnp.asarray(x).dtype), params0)  # strong-typed leaves
    if config.per_condition:  # one copy of the start per condition; every function vmapped
        n = n_cond.pop()
        params0 = jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), params0)
        evaluate_j, init_j, propose_j, accept_j = (jax.jit(jax.vmap(f)) for f in (evaluate, init, propose, accept))
    else:
        evaluate_j, init_j, propose_j, accept_j = (jax.jit(f) for f in (evaluate, init, propose, accept))
    state, ok = init_j(params0, *evaluate_j(params0, conditions))
    if not bool(jnp.all(ok)):
        raise ValueError("the initial parameters' rollout diverges (non-finite loss or gradient, or "
                         f"aux['diverged']) for condition(s) {jnp.flatnonzero(~jnp.atleast_1d(ok)).tolist()}; "
                         "start from parameters that are stable on every condition")
    initial_loss, history = state.loss, []
    for done in range(1, config.steps + 1):
        cand, opt_state = propose_j(state)
        state, entry = accept_j(state, cand, opt_state, *evaluate_j(cand, conditions))
        history.append(entry)
        if progress is not None and (done % config.chunk == 0 or done == config.steps):
            progress(done, state.loss)
    axis = 1 if config.per_condition else 0
    history = jax.tree.map(lambda *h: jnp.stack(h, axis=axis), *history)
    return TuneResult(state.params, history, initial_loss, state.aux)
