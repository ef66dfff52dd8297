"""Parallel-in-time strapdown mechanization: the discrete algorithm of the sequential
reference in ``_strapdown``, solved block by block with prefix products and cumulative sums.

Unrolled, the attitude recursion ``q_k = exp(-zeta_k) * q_{k-1} * exp(phi_k)`` is

    q_k = N_k * q_0 * B_k,   N_k = exp(-zeta_k) * ... * exp(-zeta_1),
                             B_k = exp(phi_1) * ... * exp(phi_k).

The body factor ``B`` depends on the IMU alone. Its prefix products within every block and
the velocity increments rotated into the block-start body frame, ``w_k = B_{k-1} dv_b_k
B_{k-1}^*``, are computed once, for all blocks together, before the sequential chain over
blocks. Inside a block the specific force is then ``C(N_{k-1}) C(q_0) w_k``: one 3x3 matrix
per block and one small rotation per step. The navigation-frame factor ``N`` turns by at most
~1.6e-4 rad/s, so its product over a block is taken from the second-order Magnus expansion
(third-order terms below 1e-9 rad over a 5 s block). Velocity and position are cumulative sums
of their increments.

Only the slowly varying Earth terms (``zeta``, gravity, Coriolis, radii; ``earth_rates``)
couple a step to the state before it. Within a block of ``block_size`` steps they are
evaluated on the previous iterate of the block's trajectory and the block is re-solved (a
Picard, or waveform-relaxation, iteration whose fixed point is the sequential solution). The
first iterate is the block's start state, so the first solve has constant Earth terms: they are
evaluated once per block (as scalars), the Magnus series reduces to its first term (parallel
rotation vectors commute), and two sweeps of the Coriolis recursion (coupling ``2 OMEGA_IE T``)
absorb the velocity change within the block. Later iterations re-evaluate every term per step
and make one sweep, their velocity guess being already close, or two in the middle iterations
of blocks longer than 1024 steps (the last iteration always makes one). The
remaining couplings (Schuler ``(g / R) T^2``, vertical ``(2 g / R) T^2``, transport rate) are
below 2e-4 for a 10 s block, so three iterations reproduce the sequential reference to a
fraction of a millimetre and 1e-6 m/s over ten minutes (tested). The sine and cosine of
latitude come from angle addition about the block's start latitude with short series, so an
iteration needs no transcendental function. The values of a quantity at the other end of each
step (the "previous" entry) are recovered as ``cumsum - increment`` instead of by shifting
arrays. Blocks are chained by an outer ``lax.scan``.

Performance notes (2-core CPU, XLA; measured with ``experiments/bench_mechanization.py`` and
``jax.profiler`` traces):

* The middle iteration's second Coriolis sweep makes three iterations 4-8x closer to the
  sequential reference (max relative difference 3e-9 instead of 1e-8 with 10 s blocks on the
  benchmark's 10-minute record), which is what lets the default blocks be 10 s (2048 steps at
  200 Hz) instead of 5 s: fewer, larger kernels in the chain over blocks, the forward ~9 % and
  value_and_grad ~25 % less CPU (A/B in one process, Dec 2026). The extra sweep costs
  forward-mode derivatives (``jacfwd``, 3 tangents) 10-15 %, so blocks of 1024 steps or
  fewer (the joint fit's and the paper path's) keep one sweep.

* The block loop runs ``n / block_size`` times, and its cost is the number and size of the
  kernels inside it, so everything independent of the block's start state (the body prefix
  products, ``w``, block-relative time) is hoisted out of it and vectorised over all blocks.
* Every vector is a tuple of component arrays. With stacked ``(..., 3)`` arrays, reverse mode
  turns each use of a component into a pad-and-add of the whole stack, which XLA fuses
  redundantly into dozens of large kernels per block: that, and the stacked residuals of the
  loop, made ``value_and_grad`` ~19x the forward time.
* The block body is ``jax.checkpoint``-ed: reverse mode stores only each block's start state
  and recomputes the block, instead of stacking ~160 residual arrays per block.
* Cumulative sums are two-level triangular matrix products (no ``reduce-window``); the body
  prefix products are two short ``lax.scan`` loops (within rows of 32 steps, then over the
  row totals) instead of ``associative_scan``, whose transpose is slow to run and to compile.

Backward integration solves the inverse recursion the same way, from the last sample.
"""

import jax
import jax.numpy as jnp
from jax import Array

from .rotation import dcm_from_quat
from .state import NavState
from .strapdown import StepInputs, earth_rates

_ROW = 32  # block_size must be a multiple of this


# Vectors and quaternions are tuples of their components, each an array over the steps
# (helpers also accept anything indexable by component, such as a stacked ``(3,)`` array).


def _add(*vs):
    return tuple(sum(c[1:], c[0]) for c in zip(*vs, strict=True))


def _sub(a, b):
    return tuple(x - y for x, y in zip(a, b, strict=True))


def _scale(a, s):
    return tuple(x * s for x in a)


def _dot(a, b) -> Array:
    return sum((x * y for x, y in zip(a[1:], b[1:], strict=True)), a[0] * b[0])


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _qmul(p, q):
    """Hamilton product, scalar first."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return (
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    )


def _qnormalize(q):
    return _scale(q, jax.lax.rsqrt(_dot(q, q)))


def _qrotate(q, v):
    """``q * v * conj(q)`` for unit ``q`` (``v + w t + u x t`` with ``t = 2 u x v``)."""
    u = q[1:]
    t = _scale(_cross(u, v), 2.0)
    return _add(v, _scale(t, q[0]), _cross(u, t))


def _quat_from_rotvec(phi):
    """Exponential map, with the series near zero angle (the same split as
    ``_rotation.quat_from_rotvec``, autodiff-safe at zero)."""
    theta2 = _dot(phi, phi)
    small = theta2 < 1e-4
    theta = jnp.sqrt(jnp.where(small, 1.0, theta2))
    t2 = jnp.where(small, theta2, 0.0)
    w_series = 1.0 + t2 * (-1.0 / 8.0 + t2 * (1.0 / 384.0 + t2 * (-1.0 / 46080.0)))
    k_series = 0.5 + t2 * (-1.0 / 48.0 + t2 * (1.0 / 3840.0 + t2 * (-1.0 / 645120.0)))
    w = jnp.where(small, w_series, jnp.cos(0.5 * theta))
    k = jnp.where(small, k_series, jnp.sin(0.5 * theta) / theta)
    return (w, *_scale(phi, k))


def _quat_exp_small(phi):
    """Exponential map by its series, for ``|phi| < 1e-2`` rad (error below ``|phi|^8 / 1e7``)."""
    t2 = _dot(phi, phi)
    w = 1.0 + t2 * (-1.0 / 8.0 + t2 * (1.0 / 384.0 + t2 * (-1.0 / 46080.0)))
    k = 0.5 + t2 * (-1.0 / 48.0 + t2 * (1.0 / 3840.0 + t2 * (-1.0 / 645120.0)))
    return (w, *_scale(phi, k))


def _cumsum(x: Array) -> Array:
    """Cumulative sum over the last (step) axis, in two levels of triangular matrix products.

    Rows of 32 steps are summed with a 32x32 triangular matrix, then the row totals with an
    ``R x R`` one: exact to rounding, transposes to the same form, and far cheaper on a CPU
    than ``jnp.cumsum`` (a reduce-window whose work grows with the square of the length).
    """
    n = x.shape[-1]
    r = n // _ROW
    rows = x.reshape(*x.shape[:-1], r, _ROW)
    within = rows @ jnp.triu(jnp.ones((_ROW, _ROW), x.dtype))
    offsets = within[..., -1] @ jnp.triu(jnp.ones((r, r), x.dtype), 1)
    return (within + offsets[..., None]).reshape(x.shape)


def _cumsum_v(v):
    """:func:`_cumsum` of every component, as one matrix product."""
    return tuple(_cumsum(jnp.stack(v)))


def _magnus_prefix(a):
    """Rotation vectors of ``exp(a_k) * ... * exp(a_1)`` (newest on the left) for small ``a``,
    and their increments (so that the value before step k is ``prefix - increment``).

    Second-order Magnus (BCH) expansion: ``sum a_i + 1/2 sum_i a_i x (a_1 + ... + a_{i-1})``.
    The navigation frame turns at most ~1.6e-4 rad/s, so over a block of T seconds the
    neglected third-order terms are below ``(1.6e-4 T)^3``, about 5e-10 rad for T = 5 s.
    """
    increment = _add(a, _scale(_cross(a, _sub(_cumsum_v(a), a)), 0.5))
    return _cumsum_v(increment), increment


def _sin_cos_near(lat: Array, lat0: Array, sin0: Array, cos0: Array) -> tuple[Array, Array]:
    """``sin`` and ``cos`` of ``lat`` by angle addition about ``lat0`` with series in the
    offset (arithmetic only; the offset within a block is below 1e-3 rad, where the truncation
    is below 1e-24)."""
    d = lat - lat0
    d2 = d * d
    cos_d = 1.0 + d2 * (-1.0 / 2.0 + d2 * (1.0 / 24.0 + d2 * (-1.0 / 720.0)))
    sin_d = d * (1.0 + d2 * (-1.0 / 6.0 + d2 * (1.0 / 120.0 + d2 * (-1.0 / 5040.0))))
    return sin0 * cos_d + cos0 * sin_d, cos0 * cos_d - sin0 * sin_d


def _prefix_product(q):
    """``[q_1, q_1 q_2, q_1 q_2 q_3, ...]`` along the last axis: a ``lax.scan`` over that
    (short) axis, each of whose steps multiplies across all the others at once."""

    def step(acc, x):
        acc = _qmul(acc, x)
        return acc, acc

    _, out = jax.lax.scan(
        step, tuple(c[..., 0] for c in q), [jnp.moveaxis(c[..., 1:], -1, 0) for c in q]
    )
    return tuple(
        jnp.concatenate([c[..., :1], jnp.moveaxis(o, 0, -1)], axis=-1)
        for c, o in zip(q, out, strict=True)
    )


def _body_factors(phi_b, dv_b, backward: bool):
    """Within-block body prefix products ``B`` and the velocity increments in the block-start
    body frame ``w``, components of shape ``(n_blocks, L)``, for all blocks at once.

    The prefix products are taken in two levels: within rows of 32 steps, then over the row
    totals of each block, by two short ``lax.scan`` loops over wide arrays (which, unlike
    ``associative_scan``, differentiate cheaply). Forward, step k's increment is resolved at
    the step's start, ``B_{k-1} = B_k conj(b_k)``; backward (steps newest first, inverse
    rotations) the start of step k is the state after ``B_k``.
    """
    b = _quat_from_rotvec(_scale(phi_b, -1.0) if backward else phi_b)
    nb, length = b[0].shape
    r = length // _ROW
    within = _prefix_product(tuple(c.reshape(nb, r, _ROW) for c in b))
    totals = _prefix_product(tuple(c[..., -1] for c in within))  # (nb, r)
    one = jnp.ones((nb, 1))
    before = tuple(
        jnp.concatenate([one if i == 0 else 0.0 * one, c[:, :-1]], axis=1)[..., None]
        for i, c in enumerate(totals)
    )
    prefix = tuple(c.reshape(nb, length) for c in _qmul(before, within))
    conj_b = (b[0], -b[1], -b[2], -b[3])
    at_start = prefix if backward else _qmul(prefix, conj_b)
    return prefix, _qrotate(at_start, dv_b)


def _velocity_sweeps(v0, dv_known, coriolis, dt, v_c, sign: float, sweeps: int):
    """Velocity from its increments with the Coriolis term taken from the previous sweep.

    ``v_k = v_{k-1} + sign * (dv_known_k - coriolis_k x v_c dt_k)``, ``v_c`` the Coriolis
    velocity of step k: its start, ``v_{k-1}`` forward and ``v_k`` backward. Each sweep of this
    linear recursion gains a factor ``2 OMEGA_IE T``, about 7e-4 for a 5 s block. Returns the
    velocity and its values at the other end of each step (the previous entry, found as
    ``v - sign * increment`` rather than by shifting the array).
    """
    for _ in range(sweeps):
        increment = _sub(dv_known, _scale(_cross(coriolis, v_c), dt))
        v = _add(v0, _scale(_cumsum_v(increment), sign))
        v_other = _sub(v, _scale(increment, sign))
        v_c = v_other if sign > 0 else v
    return v, v_other


def _solve_block(
    start: NavState, dt: Array, t_rel: Array, w, iterations: int, sign: float, middle_sweeps: int
):
    """Picard iteration of one block: ``sign`` +1 forward from its start state, -1 backward
    from its end state (steps newest first). Returns v, lat, lon, h and the rotation vectors
    of the navigation-frame factor N at the block's steps (v and N as component tuples).
    ``middle_sweeps``: Coriolis sweeps of the iterations between the first (two) and the last
    (one)."""
    forward = sign > 0
    lat0, h0, v0 = start.lat_rad, start.h_m, tuple(start.v_n)
    sin0, cos0 = jnp.sin(lat0), jnp.cos(lat0)
    c0 = dcm_from_quat(start.q_nb)
    u = tuple(c0[i, 0] * w[0] + c0[i, 1] * w[1] + c0[i, 2] * w[2] for i in range(3))
    # The first iterate is the start state: constant (scalar) Earth terms.
    sin_g, cos_g, h_g, v_g = sin0, cos0, h0, v0
    for m in range(iterations):
        R_M, R_N, g, ie, en = earth_rates(sin_g, cos_g, h_g, v_g[0], v_g[1])
        rate = _add(ie, en)  # of the navigation frame, omega_in_n
        coriolis = _add(ie, ie, en)
        zeta = _scale(rate, dt)
        if m == 0:  # parallel rotation vectors: the Magnus series is its first term
            theta, theta_increment = _scale(rate, -sign * t_rel), _scale(zeta, -sign)
        else:
            theta, theta_increment = _magnus_prefix(_scale(zeta, -sign))
        n_at = _sub(theta, theta_increment) if forward else theta
        dv_sf = _qrotate(_quat_exp_small(n_at), u)
        dv_sf = _sub(dv_sf, _scale(_cross(zeta, dv_sf), 0.5))
        dv_known = (dv_sf[0], dv_sf[1], dv_sf[2] + g * dt)  # and gravity
        sweeps = 2 if m == 0 else (middle_sweeps if m < iterations - 1 else 1)
        v, v_other = _velocity_sweeps(v0, dv_known, coriolis, dt, v_g, sign, sweeps)
        v_mean_dt = _scale(_add(v_other, v), 0.5 * dt)
        h = h0 - sign * _cumsum(v_mean_dt[2])
        if forward:  # Earth terms at the step's start
            h_g = h + v_mean_dt[2]
            dlat = v_mean_dt[0] / (R_M + h_g)
            dlat_lon = _cumsum_v((dlat, v_mean_dt[1] / ((R_N + h_g) * cos_g)))
            lat, lon = lat0 + dlat_lon[0], start.lon_rad + dlat_lon[1]
            lat_g, v_g = lat - dlat, v_other
        else:  # at the inverse step's unknown start; longitude with the new start latitude
            lat = lat0 - _cumsum(v_mean_dt[0] / (R_M + h))
            cos_lat = _sin_cos_near(lat, lat0, sin0, cos0)[1]
            lon = start.lon_rad - _cumsum(v_mean_dt[1] / ((R_N + h) * cos_lat))
            h_g, lat_g, v_g = h, lat, v
        sin_g, cos_g = _sin_cos_near(lat_g, lat0, sin0, cos0)
    return v, lat, lon, h, theta


def _pad_blocks(x: Array, block_size: int) -> Array:
    """``(n,)`` to ``(n_blocks, block_size)``, padded with zeros (identity steps: dt = 0, no
    rotation, no velocity change)."""
    n_blocks = max(1, -(-x.shape[0] // block_size))
    return jnp.pad(x, (0, n_blocks * block_size - x.shape[0])).reshape(n_blocks, block_size)


def parallel_strapdown(
    initial: NavState,
    steps: StepInputs,
    backward: bool = False,
    block_size: int = 2048,
    iterations: int = 3,
) -> NavState:
    """Parallel-in-time mechanization, equal to ``sequential_strapdown`` at convergence.

    Args:
        initial: the state at the first sample (forward) or at the last sample (backward).
        steps: compensated step inputs, leading axis N-1.
        backward: integrate from the last sample back to the first.
        block_size: steps per block; the Picard iteration converges like ``(T / R) g T``
            with the block length T, so blocks of a few seconds need two iterations.
        iterations: Picard iterations per block.

    Returns:
        The trajectory at all N samples (leading axis N), in increasing time either way.
    """
    if block_size % _ROW:
        raise ValueError(f"block_size must be a multiple of {_ROW}, got {block_size}")
    sign = -1.0 if backward else 1.0
    # Blocks longer than 1024 steps (the 10 s default at 200 Hz) need the middle iterations'
    # second Coriolis sweep to stay within 1e-8 of the sequential reference; shorter ones do
    # without it (it would cost their forward-mode derivatives ~15 %).
    middle_sweeps = 2 if block_size > 1024 else 1
    order = slice(None, None, -1) if backward else slice(None)
    n = steps.dt.shape[0]
    dt = _pad_blocks(steps.dt[order], block_size)  # (n_blocks, L)
    phi = tuple(_pad_blocks(c, block_size) for c in steps.phi_b[order].T)
    dv = tuple(_pad_blocks(c, block_size) for c in steps.dv_b[order].T)
    body, w = _body_factors(phi, dv, backward)
    t_rel = _cumsum(dt)  # block-relative time at the steps' ends

    @jax.checkpoint  # reverse mode keeps only each block's start state, and recomputes
    def block(state: NavState, xs):
        dt_b, t_rel_b, w_b, body_b = xs
        v, lat, lon, h, theta = _solve_block(
            state, dt_b, t_rel_b, w_b, iterations, sign, middle_sweeps
        )
        last = lambda x: tuple(c[-1] for c in x)  # noqa: E731
        q_end = _qmul(_quat_exp_small(last(theta)), _qmul(tuple(state.q_nb), last(body_b)))
        q_end, v_end = jnp.stack(_qnormalize(q_end)), jnp.stack(last(v))
        end = NavState(state.t, q_end, v_end, lat[-1], lon[-1], h[-1])
        return end, (state.q_nb, v, lat, lon, h, theta)

    _, (q_start, v, lat, lon, h, theta) = jax.lax.scan(block, initial, (dt, t_rel, w, body))
    # all attitudes at once: q_k = N_k * q_start * B_k
    q_start = tuple(c[:, None] for c in q_start.T)
    q = _qnormalize(_qmul(_quat_exp_small(theta), _qmul(q_start, body)))

    def unblock(x):
        if isinstance(x, tuple):
            return jnp.stack([c.reshape(-1)[:n] for c in x], axis=-1)
        return x.reshape(-1)[:n]

    t = steps.t_start if backward else steps.t_end
    rest = NavState(t[order], unblock(q), unblock(v), unblock(lat), unblock(lon), unblock(h))
    if backward:
        rest = jax.tree.map(lambda x: x[::-1], rest)
        return jax.tree.map(lambda a, b: jnp.concatenate([a, b[None]]), rest, initial)
    return jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), initial, rest)
