"""Shared fixtures: one robot instance per model per test session, so jitted functions are reused."""

import os
import pathlib

import pytest

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
# the suite is compile-bound on a CPU (most programs run for milliseconds after seconds of compiling): XLA's
# older fusion code generator and no LLVM optimisation compile faster and run slower: the cold suite took 0.70x
# the time (benchmarks/suite_flags.py, docs/development.md). EXOLAB_TEST_XLA_FLAGS replaces them ("" = none);
# a user's own XLA_FLAGS come after, so theirs win. Set before jax starts a backend; notebook kernels and the
# sharding subprocess inherit the environment.
FAST_COMPILE_FLAGS = os.environ.get(
    "EXOLAB_TEST_XLA_FLAGS", "--xla_cpu_use_fusion_emitters=false --xla_backend_optimization_level=0"
)
if not os.environ.get("XLA_FLAGS", "").startswith(FAST_COMPILE_FLAGS):  # xdist workers inherit the controller's
    os.environ["XLA_FLAGS"] = f"{FAST_COMPILE_FLAGS} {os.environ.get('XLA_FLAGS', '')}".strip()
# what a compute-bound test's own jit passes as `compiler_options` (they override XLA_FLAGS for that program):
# XLA's defaults, which the flags above turned off
XLA_DEFAULT_OPTIONS = {"xla_backend_optimization_level": 3, "xla_cpu_use_fusion_emitters": True}
# simulated datasets are cached for the run beside pytest's own cache (workers and notebook kernels share it)
os.environ.setdefault("EXOLAB_CACHE_DIR", str(pathlib.Path(__file__).parents[1] / ".pytest_cache" / "exolab"))

from mjx_models import ALL_MODELS, load  # noqa: E402

_ROBOTS = {}


def robot_for(name: str, **overrides):
    key = (name, tuple(sorted(overrides.items())))
    if key not in _ROBOTS:
        _ROBOTS[key] = load(name, config_overrides=overrides or None)
    return _ROBOTS[key]


@pytest.fixture
def optimised_compile():
    """`compiler_options` for a test whose program runs long enough that XLA's full optimisation pays."""
    return dict(XLA_DEFAULT_OPTIONS)


@pytest.fixture(params=ALL_MODELS)
def any_robot(request):
    return robot_for(request.param)


def central_fd(f, x, eps):
    """Central finite-difference gradient of scalar f at a flat float array x."""
    import numpy as np

    x = np.asarray(x, np.float64)
    g = np.zeros_like(x)
    for i in range(x.size):
        e = np.zeros_like(x)
        e.flat[i] = eps[i] if np.ndim(eps) else eps
        g.flat[i] = (float(f(x + e)) - float(f(x - e))) / (2 * e.flat[i])
    return g


def jacfwd_and_fd(loss, x0, eps):
    """Forward-mode gradient (n,) of scalar `loss` at the flat float32 array x0 (n,) and its central finite
    differences, both from one compiled program: the jvp over the n basis tangents returns the primal too, so
    the 2n finite-difference evaluations reuse the gradient's program instead of compiling `loss` again."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    basis = jnp.eye(np.size(x0), dtype=jnp.float32)
    value_and_jac = jax.jit(lambda x: jax.vmap(lambda t: jax.jvp(loss, (x,), (t,)))(basis))
    grad = np.asarray(value_and_jac(jnp.asarray(x0, jnp.float32))[1])
    fd = central_fd(lambda x: value_and_jac(jnp.asarray(x, jnp.float32))[0][0], x0, eps)
    return grad, fd
