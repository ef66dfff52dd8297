"""The compiler options of the big programs (pdpas_jax/_core/compile.py): set on this jaxlib,
accepted by its XLA (a jaxlib without the option would fail every first run), and computing
what the default compilation computes to the last bits."""

import re

import jax
import jax.numpy as jnp
import jaxlib
import numpy as np

import pdpas_jax as pj


def test_options_are_set_on_a_jaxlib_that_has_them():
    version = tuple(int(x) for x in re.findall(r"\d+", jaxlib.__version__)[:2])
    assert bool(pj.COMPILER_OPTIONS) == (version >= (0, 10))


def test_options_compile_and_compute_as_the_default():
    x = jnp.linspace(-3.0, 3.0, 1001)
    f = lambda v: jnp.sin(v) * jnp.exp(-v * v) + jnp.arctan2(v, 0.7)  # noqa: E731
    with_options = jax.jit(f, compiler_options=pj.COMPILER_OPTIONS)(x)
    plain = jax.jit(f)(x)
    # the emitters may differ in the last bits (a fused multiply-add, an arctangent), no more
    np.testing.assert_allclose(np.asarray(with_options), np.asarray(plain), rtol=0, atol=4e-16)
    assert with_options.dtype == jnp.float64


def test_matrix_products_compile_and_compute_as_the_default():
    # the YNNPACK option changes how products are lowered (pdpas_jax/_core/compile.py)
    version = tuple(int(x) for x in re.findall(r"\d+", jaxlib.__version__)[:2])
    if version == (0, 10):
        assert pj.COMPILER_OPTIONS["xla_cpu_experimental_ynn_fusion_type"] == ""
    rng = np.random.default_rng(3)
    A = jnp.asarray(rng.normal(size=(27, 27)) / 27.0)
    P0 = jnp.asarray(np.eye(27))

    def f(A, P):
        def step(P, _):  # a covariance propagation: products of 27x27 and 9x27 matrices
            P = A @ P @ A.T + 1e-3 * jnp.eye(27)
            return P, P[:9] @ A[:, :9]
        return jax.lax.scan(step, P, None, length=50)

    with_options = jax.jit(f, compiler_options=pj.COMPILER_OPTIONS)(A, P0)
    plain = jax.jit(f)(A, P0)
    for a, b in zip(with_options, plain, strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-15)
