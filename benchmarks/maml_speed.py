"""Wall time of one MAML outer epoch over the 112-task dataset, vmapped vs a per-task Python loop.

Both variants use the same network, episode and second-order meta-gradient. The loop variant runs the
way most PyTorch MAML code does: for each task of the meta-batch, a jitted adapt-and-query-gradient call,
gradients summed on the host side, then one outer update. Also prints each Table I configuration's
epoch time (4 decoders × {5,8,10}-way × {1..4}-shot) and the sweep's projected wall time at 4000 epochs
× `--seeds` (projection = wall time compiling all configurations concurrently + Σ 4000 × measured epoch time).

    python benchmarks/maml_speed.py                       # this CPU, the small dataset
    python benchmarks/maml_speed.py --full --table1       # on a GPU: the study's dataset and the sweep
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ThreadPoolExecutor, wait

import jax
import jax.numpy as jnp
import numpy as np
import optax
from bench_timing import compile_and_mean

from exolab.sweep import SHORT
from learners.maml import MAMLConfig, decoder_predict, make_maml
from learners.maml_grid import GridMAML
from learners.memory import check_fits
from learners.meta_train import chunk_step
from learners.networks.decoders import (
    CONV_IMPLS,
    DECODERS,
    DEFAULT_DECIMATE,
    LSTM_IMPLS,
    RECURRENT,
    default_conv,
    default_unroll,
    make_decoder,
)
from tasks import myo, myo_cache
from tasks.taskset import normalise, sample_episode, stats


def _vmapped_epoch(ts, decoder, cfg: MAMLConfig, seeds: int, variant: tuple[int, str, int] | None = None,
                   shapes=None, conv: str | None = None, chunk: int = 1):
    """(jitted epoch over `seeds` restarts, its arguments); `variant` (unroll, lstm, decimate) for the recurrent
    decoders' scans; `shapes` ((n_way, k_shot), ...): those configurations as one GridMAML program instead of
    cfg's; `conv` the CNN encoder's convolutions (default: the backend's); `chunk` > 1: the program is
    `meta_train.chunk_step`'s, `chunk` epochs per call (the state donated: pass each call's state to the next)."""
    hp = ({k: v for k, v in zip(("unroll", "lstm", "decimate"), variant, strict=True) if v is not None}
          if variant is not None and decoder in RECURRENT else {})  # decimate None: make_decoder's default
    hp |= {"conv": conv} if conv is not None else {}
    dec = make_decoder(decoder, ts.horizon // ts.target_stride, ts.targets.shape[-1], **hp)
    maml = make_maml(cfg, decoder_predict(dec))
    maml = maml if shapes is None else GridMAML(maml, tuple(shapes))
    keys = jax.random.split(jax.random.PRNGKey(0), seeds)
    p0 = dec.init_seeds(keys, ts.signals[0, 0, : ts.window])
    state = jax.vmap(maml.init)(p0)
    tasks, shots = jnp.arange(ts.n_tasks), jnp.arange(ts.n_shots)
    if chunk > 1:  # the host loop's program (learners.meta_train.train): `chunk` epochs as one call
        per_seed = lambda a: jnp.broadcast_to(a, (seeds, *a.shape))  # noqa: E731
        return chunk_step(maml), (state, ts, per_seed(tasks), per_seed(shots), keys, None, np.int32(0),
                                  np.int32(chunk))
    step = jax.jit(jax.vmap(maml.outer_step, in_axes=(0, None, None, None, 0)))
    return step, (state, ts, tasks, shots, keys)


def vmapped_epoch_s(ts, decoder, cfg: MAMLConfig, seeds: int, repeats: int, conv: str | None = None):
    step, args = _vmapped_epoch(ts, decoder, cfg, seeds, conv=conv)
    return compile_and_mean(lambda *a: step(*a)[0], *args, repeats=repeats)


def _compile(ts, decoder, cfg: MAMLConfig, seeds: int, variant: tuple[int, str, int] | None, shapes=None,
             chunk: int = 1):
    """(ahead-of-time compiled epoch, its arguments, compile seconds); runs in a worker thread."""
    step, args = _vmapped_epoch(ts, decoder, cfg, seeds, variant, shapes, chunk=chunk)
    t = time.perf_counter()
    compiled = step.lower(*args).compile()
    return compiled, args, time.perf_counter() - t


def table1(ts, decoders: list[str], windows: int, seeds: int, repeats: int, workers: int,
           unrolls: tuple[int, ...] = (1,), shots: tuple[int, ...] = (1, 2, 3, 4),
           ways: tuple[int, ...] = (5, 8, 10), grid: bool = False, lstms: tuple[str, ...] = ("fused",),
           decimates: tuple[int, ...] = (1,), chunk: int = 1) -> None:
    """Print each Table I configuration's compile and epoch time and the sweep's projected wall time.

    Configurations compile concurrently in `workers` threads (XLA compiles outside the GIL), then each
    compiled epoch is timed alone on the device. Projection = compile wall time + Σ 4000 × epoch time, per
    recurrent variant, (unroll, lstm, decimate) in `unrolls` × `lstms` × `decimates` (unroll and lstm: the same
    functions; decimate: the LSTMs over the window decimated by that factor; the attention decoder has no
    recurrent scan and runs once). `chunk` > 1: each epoch is timed inside calls of `chunk` epochs
    (`meta_train.chunk_step`, what `exolab sweep` runs), epoch ms = call time / chunk.
    With `grid`, also each decoder's configurations as one GridMAML program (`exolab sweep --group all`):
    its epoch time against the sum of the configurations' own.
    """
    variants = [(u, m, f) for u in unrolls for m in lstms for f in decimates]
    configs = [(d, u, n, k) for d in decoders for u in (variants if d in RECURRENT else variants[:1])
               for n in ways for k in shots]
    t = time.perf_counter()
    with ThreadPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(_compile, ts, d, MAMLConfig(n_way=n, k_shot=k, windows_per_shot=windows), seeds, u,
                               chunk=chunk) for d, u, n, k in configs]
        wait(futures)
    compile_wall = time.perf_counter() - t
    print(f"\ncompiled {len(configs)} configurations in {compile_wall:.0f} s wall ({workers} threads)\n\n"
          f"| decoder | unroll, lstm, decimate | N | K | compile s (concurrent) | epoch ms ({seeds} seeds"
          f"{f', {chunk} epochs per call' if chunk > 1 else ''}) | 4000 epochs s |\n"
          "|---|---|---|---|---|---|---|", flush=True)
    run_s = {u: 0.0 for u in variants}
    single: dict = {}  # (decoder, (unroll, lstm)) -> [((n, k), epoch s)] of the configurations that ran
    for (d, u, n, k), fut in zip(configs, futures, strict=True):
        try:
            compiled, args, c = fut.result()
            check_fits(compiled, jax.devices()[0], f"{d} {n}-way {k}-shot")  # on a CPU, OOM kills the benchmark
            out = compiled(*args)[0]  # chunk > 1: the state is donated, each call takes the last one's
            jax.block_until_ready(out)
            t = time.perf_counter()
            for _ in range(repeats):
                out = compiled(*((out,) + args[1:] if chunk > 1 else args))[0]
            jax.block_until_ready(out)
            e = (time.perf_counter() - t) / repeats / chunk
        except (jax.errors.JaxRuntimeError, MemoryError, ValueError) as err:
            print(f"| {d} | {_label(d, u)} | {n} | {k} | N/A | N/A | {str(err).splitlines()[0]} |", flush=True)
            continue
        for v in variants if d not in RECURRENT else (u,):
            run_s[v] += 4000 * e
        single[(d, u)] = single.get((d, u), []) + [((n, k), e)]
        print(f"| {d} | {_label(d, u)} | {n} | {k} | {c:.1f} | {e * 1e3:.1f} | {4000 * e:.0f} |",
              flush=True)
    n_cfg = len(decoders) * len(ways) * len(shots)
    for u in variants:
        ran = sum(len(r) for (d, v), r in single.items() if v == u or d not in RECURRENT)
        skipped = f" ({n_cfg - ran} N/A, not counted)" if ran < n_cfg else ""
        print(f"\nprojected sweep time of the {ran} of {n_cfg} configurations that ran{skipped} × 4000 epochs × "
              f"{seeds} seeds, "
              f"recurrent decoders at unroll {u[0]}, lstm {u[1]}, decimate {u[2] or 'default'}: "
              f"{run_s[u] / 3600:.2f} h running (+ {compile_wall:.0f} s compiling all {len(configs)} programs)",
              flush=True)
    if grid:
        _grid_table(ts, single, windows, seeds, repeats)


def _grid_table(ts, single: dict, windows: int, seeds: int, repeats: int) -> None:
    """Each decoder's configurations as one GridMAML program: epoch time vs the sum of their own epochs."""
    print(f"\n| decoder | unroll, lstm, decimate | configurations | compile s | grid epoch ms ({seeds} seeds) "
          "| Σ own epochs ms | speed-up | 4000 epochs s |\n|---|---|---|---|---|---|---|---|", flush=True)
    total = {}
    with ThreadPoolExecutor(max_workers=max(1, len(single))) as pool:  # compile concurrently, time alone
        futures = {g: pool.submit(_compile, ts, g[0], MAMLConfig(windows_per_shot=windows), seeds, g[1],
                                  [s for s, _ in runs]) for g, runs in single.items()}
        wait(list(futures.values()))
    for (d, u), runs in single.items():
        shapes = [s for s, _ in runs]
        own = sum(e for _, e in runs)
        try:
            compiled, args, c = futures[(d, u)].result()
            check_fits(compiled, jax.devices()[0], f"the {d} grid")
            _, e = compile_and_mean(lambda *a, f=compiled: f(*a)[0], *args, repeats=repeats)
        except (jax.errors.JaxRuntimeError, MemoryError, ValueError) as err:
            print(f"| {d} | {_label(d, u)} | {len(shapes)} | N/A | N/A | {own * 1e3:.1f} | N/A | "
                  f"{str(err).splitlines()[0]} |")
            continue
        total[u] = total.get(u, 0.0) + 4000 * e
        print(f"| {d} | {_label(d, u)} | {len(shapes)} | {c:.1f} | {e * 1e3:.1f} | {own * 1e3:.1f} | "
              f"{own / e:.2f}× | {4000 * e:.0f} |", flush=True)
    for u, t in total.items():
        print(f"\nprojected sweep time with one grid program per decoder, unroll {u[0]}, lstm {u[1]}, "
              f"decimate {u[2] or 'default'}: "
              f"{t / 3600:.2f} h running", flush=True)


def _label(decoder: str, variant: tuple[int, str, int | None]) -> str:
    u, m, f = variant
    return f"{u}, {m}, {f if f is not None else DEFAULT_DECIMATE.get(decoder, 1)}" if decoder in RECURRENT else "—"


def loop_epoch_s(ts, decoder, cfg: MAMLConfig, repeats: int):
    # the loop's per-task program has unbatched weights, where flax's nn.Conv is a plain convolution
    dec = make_decoder(decoder, ts.horizon // ts.target_stride, ts.targets.shape[-1], conv="xla")
    maml = make_maml(cfg, decoder_predict(dec))
    params = dec.init(jax.random.PRNGKey(0), ts.signals[0, 0, : ts.window])
    opt = optax.adam(cfg.outer_lr)
    opt_state = opt.init(params)
    sample = jax.jit(lambda k, ts: sample_episode(k, ts, jnp.arange(ts.n_tasks), cfg.n_way, cfg.k_shot,
                                                  cfg.windows_per_shot))

    @jax.jit
    def task_grad(p, sx, sy, qx, qy):
        return jax.grad(lambda p: maml.task_loss(maml.adapt(p, sx, sy)[0], qx, qy))(p)

    update = jax.jit(lambda g, s, p: opt.update(g, s, p))

    def epoch(params, opt_state):
        ep = sample(jax.random.PRNGKey(1), ts)
        total = None
        for i in range(cfg.n_way):  # one task at a time
            g = task_grad(params, ep.support_x[i], ep.support_y[i], ep.query_x[i], ep.query_y[i])
            total = g if total is None else jax.tree.map(jnp.add, total, g)
        u, opt_state = update(jax.tree.map(lambda a: a / cfg.n_way, total), opt_state, params)
        return optax.apply_updates(params, u), opt_state

    return compile_and_mean(lambda p, s: epoch(p, s)[0], params, opt_state, repeats=repeats)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--full", action="store_true", help="the study's dataset (default: the small config)")
    p.add_argument("--table1", action="store_true", help="also time every Table I configuration")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--windows", type=int, default=16, help="windows per repetition")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--decoders", default=",".join(DECODERS), help="decoders timed by --table1")
    p.add_argument("--compile-workers", type=int, default=8, help="threads compiling --table1 configurations")
    p.add_argument("--skip-base", action="store_true", help="only the --table1 timings")
    p.add_argument("--unroll", default=None, help="comma-separated LSTM scan unroll factors timed by --table1 "
                   "(default: this backend's default_unroll())")
    p.add_argument("--lstm", default="fused", help="comma-separated LSTM implementations timed by --table1 "
                   f"({', '.join(LSTM_IMPLS)}: the same function, one scan for both directions or flax's two)")
    p.add_argument("--decimate", default=None, help="comma-separated decimation factors of the recurrent decoders' "
                   "windows timed by --table1 (default: make_decoder's, DEFAULT_DECIMATE)")
    p.add_argument("--chunk", type=int, default=1, help="--table1: time epochs inside calls of this many epochs "
                   "(meta_train.chunk_step, the host loop's program; default 1: one call per epoch)")
    p.add_argument("--shots", default="1,2,3,4", help="K values timed by --table1")
    p.add_argument("--ways", default="5,8,10", help="N values timed by --table1")
    p.add_argument("--conv", default=None, help="comma-separated CNN encoder implementations timed by the base "
                   f"table ({', '.join(CONV_IMPLS)}: the same function; default: the backend's default_conv())")
    p.add_argument("--meta-batches", default="12,112", help="meta-batch sizes (tasks) timed by the base table")
    p.add_argument("--grid", action="store_true",
                   help="with --table1, also time each decoder's configurations as one GridMAML program")
    a = p.parse_args()
    print(f"device: {jax.devices()[0].device_kind} ({jax.default_backend()}), jax {jax.__version__}", flush=True)
    t = time.perf_counter()
    ds = myo_cache.dataset(myo.default_config() if a.full else myo.small_config(), jax.random.PRNGKey(0))
    ts = normalise(ds.tasks, *stats(ds.tasks, np.arange(ds.tasks.n_tasks)))
    print(f"dataset: {ts.n_tasks} tasks × {ts.n_shots} shots, {ts.signals.shape[2]} samples "
          f"({time.perf_counter() - t:.0f} s)", flush=True)
    print("\n| meta-batch | variant | compile s | epoch ms | speed-up vs loop |\n|---|---|---|---|---|")
    convs = a.conv.split(",") if a.conv else [default_conv()]
    for n_way in () if a.skip_base else (int(n) for n in a.meta_batches.split(",")):
        cfg = MAMLConfig(n_way=n_way, windows_per_shot=a.windows)
        c_l, e_l = loop_epoch_s(ts, "attention_cnn_lstm", cfg, a.repeats)
        print(f"| {n_way} tasks | per-task Python loop, 1 seed | {c_l:.1f} | {e_l * 1e3:.0f} | 1.0 |", flush=True)
        for conv in convs:
            c_v, e_v = vmapped_epoch_s(ts, "attention_cnn_lstm", cfg, 1, a.repeats, conv)
            print(f"| {n_way} tasks | vmapped, conv {conv}, 1 seed | {c_v:.1f} | {e_v * 1e3:.0f} | {e_l / e_v:.1f} |",
                  flush=True)
            if a.seeds > 1:
                c_s, e_s = vmapped_epoch_s(ts, "attention_cnn_lstm", cfg, a.seeds, a.repeats, conv)
                print(f"| {n_way} tasks | vmapped, conv {conv}, {a.seeds} seeds | {c_s:.1f} | {e_s * 1e3:.0f} | "
                      f"{a.seeds * e_l / e_s:.1f} (per seed) |", flush=True)
    if a.table1:
        alias = {short: name for name, short in SHORT.items()}  # the sweep's names work here too
        unrolls = tuple(int(u) for u in a.unroll.split(",")) if a.unroll else (default_unroll(),)
        table1(ts, [alias.get(d, d) for d in a.decoders.split(",")], a.windows, a.seeds, a.repeats, a.compile_workers,
               unrolls, tuple(int(k) for k in a.shots.split(",")),
               tuple(int(n) for n in a.ways.split(",")), a.grid, tuple(a.lstm.split(",")),
               tuple(int(f) for f in a.decimate.split(",")) if a.decimate else (None,), a.chunk)

if __name__ == "__main__":
    main()
