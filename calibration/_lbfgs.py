"""An L-BFGS solver for the joint fit (``optax.lbfgs`` with its zoom line search), as an
alternative to the Levenberg-Marquardt of ``_joint``.

Levenberg-Marquardt needs a Jacobian: ``_joint`` builds a Gauss-Newton curvature model from the
INS error equations (cheap, but a model) and solves the dense normal equations. L-BFGS needs
only the exact gradient of ``0.5 |r(x)|^2`` (one reverse-mode pass through the mechanization
per evaluation) and builds its curvature from the gradients it sees; it scales to many more
spline coefficients, but on a least-squares problem it has to learn the curvature that
Gauss-Newton gets in one step, so it needs many more evaluations.

The parameters are preconditioned (``x = x0 + D z``) by the Gauss-Newton standard deviations
``D = 1 / sqrt(diag(J^T J))`` of the curvature model at the start (the same scaling as
Marquardt's damping), without which the problem's units (rad, m/s, rad/s of bias) make the
quasi-Newton start hopeless. The loop is ``lax.while_loop`` under ``jit``: one compilation per
problem shape.

:func:`solve_joint_lbfgs` returns a :class:`~calibration.JointFit`-compatible subset
(parameters, cost, iterations); ``experiments/bench_solvers.py`` compares the two solvers.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from ._error_model import model_jacobian
from ._joint import (
    DEFAULT_JOINT,
    JointConfig,
    JointParams,
    JointProblem,
    _forward,
    columns,
    pack,
    unpack,
)


class LbfgsConfig(NamedTuple):
    """Static settings of :func:`solve_joint_lbfgs` (hashable)."""

    max_iterations: int = 200
    memory_size: int = 20
    gtol: float = 1e-3  # stop when max |g_i| D_i (gradient in sigma units) is below this
    max_linesearch_steps: int = 20


class LbfgsResult(NamedTuple):
    params: JointParams
    x: Array  # (P,) parameter vector
    cost: Array  # () 0.5 |r|^2 (data and priors)
    iterations: Array  # () int
    evaluations: Array  # () int, value-and-gradient evaluations (line search included)
    grad_scaled: Array  # () max |g_i| D_i at the end
    cost_history: Array  # (max_iterations + 1,) cost after each iteration (NaN after the end)


def _x0(problem: JointProblem, cols):
    pr = problem.priors
    return pack(
        JointParams(pr.rpy, pr.v_n, pr.anchor, pr.lever_arm_b, jnp.zeros(3),
                    problem.coef0[:, :3], problem.coef0[:, 3:], jnp.zeros(3), jnp.zeros(3)),
        cols,
    )  # fmt: skip


def solve_joint_lbfgs(
    problem: JointProblem,
    config: JointConfig = DEFAULT_JOINT,
    lbfgs: LbfgsConfig = LbfgsConfig(),  # noqa: B008 (NamedTuple: immutable)
    x0: Array | None = None,
) -> LbfgsResult:
    """Minimise the joint fit's cost by preconditioned L-BFGS (pure, traceable; jit it).

    Args:
        problem: from :func:`calibration.joint_problem`.
        config: the joint fit's static settings (the same parameter layout as LM).
        lbfgs: the solver's settings.
        x0: start (default: the prior means, as the LM fit starts).
    """
    K = problem.coef0.shape[0]
    cols = columns(config, K)
    x0 = _x0(problem, cols) if x0 is None else x0

    def residual(x):
        data, prior, _ = _forward(x, problem, cols, config)
        return jnp.concatenate([data, prior])

    # Preconditioner: Gauss-Newton sigmas of the curvature model at x0.
    data, _, aux = _forward(x0, problem, cols, config)
    p0 = unpack(x0, problem, cols)
    J_data = model_jacobian(
        aux.traj, aux.imu_c, aux.pred, problem.fixes, p0.rpy, p0.lever_arm_b, problem.anchor.A,
        problem.knot_t0, problem.knot_spacing, cols, config.chunk, config.use_position,
    )  # fmt: skip
    J_prior = jax.jacfwd(lambda x: _forward(x, problem, cols, config)[1])(x0)
    h = jnp.sum(J_data**2, 0) + jnp.sum(J_prior**2, 0)
    D = 1.0 / jnp.sqrt(jnp.maximum(h, 1e-12 * jnp.max(h)))

    def cost(z):
        r = residual(x0 + D * z)
        return 0.5 * jnp.sum(r * r)

    import optax  # here, not with the module: every `pdpas` command imports calibration

    opt = optax.lbfgs(
        memory_size=lbfgs.memory_size,
        linesearch=optax.scale_by_zoom_linesearch(max_linesearch_steps=lbfgs.max_linesearch_steps),
    )
    value_and_grad = optax.value_and_grad_from_state(cost)
    z0 = jnp.zeros_like(x0)
    history0 = jnp.full(lbfgs.max_iterations + 1, jnp.nan).at[0].set(cost(z0))

    def step(carry):
        z, state, it, evals, _, hist = carry
        value, grad = value_and_grad(z, state=state)
        updates, state = opt.update(grad, state, z, value=value, grad=grad, value_fn=cost)
        z = optax.apply_updates(z, updates)
        ls = optax.tree_utils.tree_get(state, "info")
        n_ls = jnp.asarray(ls.num_linesearch_steps if ls is not None else 1)
        g = optax.tree_utils.tree_get(state, "grad")
        gmax = jnp.max(jnp.abs(g))
        v = optax.tree_utils.tree_get(state, "value")
        return z, state, it + 1, evals + 1 + n_ls, gmax, hist.at[it + 1].set(v)

    def cond(carry):
        _, _, it, _, gmax, _ = carry
        return (it < lbfgs.max_iterations) & (gmax > lbfgs.gtol)

    init = (z0, opt.init(z0), jnp.asarray(0), jnp.asarray(0), jnp.asarray(jnp.inf), history0)
    z, _, it, evals, gmax, hist = jax.lax.while_loop(cond, step, init)
    x = x0 + D * z
    return LbfgsResult(unpack(x, problem, cols), x, cost(z), it, evals, gmax, hist)


fit_joint_lbfgs = jax.jit(solve_joint_lbfgs, static_argnames=("config", "lbfgs"))
