"""Benchmark of the strapdown mechanization: the sequential reference (a) against the
parallel-in-time default (b), forward and value_and_grad of a velocity loss, for 1e4, 1e5 and
1e6 samples at 200 Hz, single trajectories and vmapped batches of 64; and, on one 10-minute
200 Hz record, both against a scalar numba loop of the same algorithm
(``_numba_strapdown.py``, checked equal to ``pj.mechanize``), the gradient also by forward
mode (3 ``jvp``, as the calibration fits' ``jacfwd``), with the first call of a fresh
process with no compilation cache; and the floor of any blocked scheme built on the per-sample
step: one exact pass vectorised over blocks of 120 steps, started from the numba loop's own
block start states (``exact_pass_over_blocks``).

Run: ``python experiments/bench_mechanization.py`` (``--quick`` for a smoke run of the sweep,
``--targets-only`` for the 10-minute comparison alone; numba comes with the ``bench`` extra).
Writes ``experiments/results/bench_mechanization.json``.
"""

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from functools import partial
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import pdpas_jax as pj  # noqa: E402

sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
from _common import first_call_time, median_time, print_table, target, write_results  # noqa: E402

RATE = 200.0


def synthetic_imu(n: int, seed: int = 0) -> tuple[pj.NavState, pj.Imu]:
    """A manoeuvring IMU record (smooth rates, 1-2 g of specific force); the mechanization's
    cost does not depend on the values, only on their number."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / RATE
    freqs = rng.uniform(0.01, 1.0, (4, 3))
    omega = sum(
        0.2 * np.sin(2 * np.pi * f * t[:, None] + p)
        for f, p in zip(freqs, rng.uniform(0, 6, (4, 3)), strict=True)
    )
    f_b = np.array([0.0, 0.0, -9.81]) + 3.0 * np.sin(0.05 * t[:, None] + np.array([0.0, 1.0, 2.0]))
    imu = pj.Imu(jnp.asarray(t), jnp.asarray(omega / RATE), jnp.asarray(f_b / RATE))
    s0 = pj.NavState(
        jnp.float64(0.0),
        jnp.array([1.0, 0.0, 0.0, 0.0]),
        jnp.array([60.0, 0.0, 0.0]),
        jnp.float64(0.5733),
        jnp.float64(-1.9965),
        jnp.float64(1500.0),
    )
    return s0, imu


def tile_batch(tree, b: int):
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (b, *jnp.shape(x))), tree)


def make_functions(method: str):
    def forward(s0, imu):
        return pj.strapdown(s0, imu, method=method).v_n

    def loss(gyro_bias, s0, imu):
        errors = pj.SensorErrors.zeros()._replace(gyro_bias=gyro_bias)
        traj = pj.strapdown(s0, imu, errors, method=method)
        return jnp.mean(jnp.sum(traj.v_n**2, axis=-1))

    grad = jax.value_and_grad(loss)
    single = {"forward": jax.jit(forward), "value_and_grad": jax.jit(grad)}
    batch = {
        "forward": jax.jit(jax.vmap(forward)),
        "value_and_grad": jax.jit(jax.vmap(grad, in_axes=(None, 0, 0))),
    }
    return single, batch


def forward_mode_value_and_grad(method: str):
    """The loss of :func:`make_functions` and its gradient by forward mode: one ``jvp`` per
    parameter (3, vmapped), as the calibration fits differentiate (``jacfwd``)."""

    def loss(gyro_bias, s0, imu):
        errors = pj.SensorErrors.zeros()._replace(gyro_bias=gyro_bias)
        return jnp.mean(jnp.sum(pj.strapdown(s0, imu, errors, method=method).v_n ** 2, axis=-1))

    def value_and_grad(gyro_bias, s0, imu):
        tangent = lambda t: jax.jvp(lambda b: loss(b, s0, imu), (gyro_bias,), (t,))  # noqa: E731
        return jax.vmap(tangent, out_axes=(None, 0))(jnp.eye(gyro_bias.shape[0]))

    return jax.jit(value_and_grad)


def lower_compile_cpu(fn, *args) -> dict:
    """CPU seconds (all threads) to trace and lower ``fn`` and to compile it with XLA, and the
    number of fused kernels of the compiled program (its size, which sets the compile time)."""
    c0 = time.process_time()
    lowered = fn.lower(*args)
    c1 = time.process_time()
    compiled = lowered.compile()
    c2 = time.process_time()
    return dict(
        trace_lower_cpu_s=c1 - c0,
        compile_cpu_s=c2 - c1,
        fusions=compiled.as_text().count("fusion("),
    )


def compiled_bytes(fn, *args) -> int:
    """Peak buffer estimate from XLA's memory analysis: arguments + outputs + temporaries."""
    try:
        m = fn.lower(*args).compile().memory_analysis()
        return int(m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes)
    except Exception:  # memory analysis is not available on every backend
        return -1


# A fresh process: import, inputs, then the first call of the jitted parallel forward (trace,
# lower, compile, run) on the 10-minute record, timed alone.
FIRST_CALL = """
import sys, time
sys.path.insert(0, sys.argv[1])
import jax
jax.config.update("jax_enable_x64", True)
entry = sys.argv[2]
if len(sys.argv) > 3:
    from pdpas_jax.app import enable_compilation_cache
    enable_compilation_cache(sys.argv[3])
import pdpas_jax as pj
from bench_mechanization import synthetic_imu
s0, imu = synthetic_imu(120_000)
jax.block_until_ready(imu)
if entry == "mechanize":  # the package's compiled entry point (its compiler options)
    fn = lambda s, i: pj.mechanize(s, i, block_size=2048).v_n
else:  # a user's own jit of the traceable function, XLA's default options
    fn = jax.jit(lambda s, i: pj.strapdown(s, i).v_n)
t0, c0 = time.perf_counter(), time.process_time()
jax.block_until_ready(fn(s0, imu))
print(time.perf_counter() - t0, time.process_time() - c0)
"""


def first_call_fresh_process(
    cache: str | None = None, entry: str = "jit"
) -> tuple[float, float]:
    """Wall and CPU seconds (all threads) of the first call in a new process (no persistent
    cache unless ``cache``): ``entry`` "jit", a ``jax.jit`` of ``pj.strapdown`` as a user
    composes it; "mechanize", ``pj.mechanize`` (compiled with the package's options,
    ``pj.COMPILER_OPTIONS``)."""
    env = {**os.environ, "PDPAS_CACHE_DIR": "off"}
    argv = [sys.executable, "-c", FIRST_CALL, str(Path(__file__).parent)]
    p = subprocess.run(
        argv + [entry] + ([cache] if cache else []),
        capture_output=True, text=True, env=env, timeout=600,
    )  # fmt: skip
    if p.returncode:
        raise RuntimeError(p.stderr[-2000:])
    wall, cpu = p.stdout.split()[-2:]
    return float(wall), float(cpu)


def median_wall_cpu(fn, repeats: int) -> tuple[float, float]:
    """Median wall and CPU seconds (this process, all threads) of ``fn()``, after a warm-up
    call. On a shared, loaded machine the CPU time is the steadier measure; numba's loop is
    single-threaded, XLA may use more than one thread, so both are reported."""
    jax.block_until_ready(fn())
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        jax.block_until_ready(fn())
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall), statistics.median(cpu)


def numba_reference(s0: pj.NavState, imu: pj.Imu, repeats: int):
    """The numba loop's trajectory and median seconds (after its compilation), or ``None``
    without numba."""
    try:
        from _numba_strapdown import strapdown_numba
    except ImportError:
        print("numba not installed (pip install -e .[bench]): no reference loop")
        return None
    args = [np.asarray(x) for x in (imu.t, imu.dtheta_b, imu.dv_b, s0.q_nb, s0.v_n)]
    args += [float(s0.lat_rad), float(s0.lon_rad), float(s0.h_m)]
    out = strapdown_numba(*args)  # compiles
    return out, median_wall_cpu(lambda: strapdown_numba(*args), repeats)


_K = pj.WGS84_B * pj.GAMMA_POLE / (pj.WGS84_A * pj.GAMMA_EQUATOR) - 1.0
_M = pj.OMEGA_IE**2 * pj.WGS84_A**2 * pj.WGS84_B / pj.WGS84_GM


def _exact_step(anchor, state, inputs):
    """The step of ``_numba_strapdown`` on arrays of components (one entry per block).

    ``anchor``: ``None`` for ``sin``/``cos`` of the latitude at every step, as the numba loop;
    or each block's start latitude with its sine and cosine, for angle addition with series in
    the offset (below 1e-3 rad within a block, truncation below 1e-24): no transcendental
    function in the loop.
    """
    qw, qx, qy, qz, vn, ve, vd, la, lo, hh = state
    dt, (bw, bx, by, bz), (dbx, dby, dbz) = inputs
    if anchor is None:
        s, c = jnp.sin(la), jnp.cos(la)
    else:
        d = la - anchor[0]
        d2 = d * d
        cos_d = 1.0 + d2 * (-1.0 / 2.0 + d2 * (1.0 / 24.0 + d2 * (-1.0 / 720.0)))
        sin_d = d * (1.0 + d2 * (-1.0 / 6.0 + d2 * (1.0 / 120.0 + d2 * (-1.0 / 5040.0))))
        s = anchor[1] * cos_d + anchor[2] * sin_d
        c = anchor[2] * cos_d - anchor[1] * sin_d
    w2 = 1.0 - pj.WGS84_E2 * s * s
    inv_w = jax.lax.rsqrt(w2)
    r_n = pj.WGS84_A * inv_w
    r_m = r_n * (1.0 - pj.WGS84_E2) / w2
    ha = hh / pj.WGS84_A
    g = pj.GAMMA_EQUATOR * (1.0 + _K * s * s) * inv_w
    g = g * (1.0 - 2.0 * (1.0 + pj.WGS84_F + _M - 2.0 * pj.WGS84_F * s * s) * ha + 3.0 * ha * ha)
    iex, iez = pj.OMEGA_IE * c, -pj.OMEGA_IE * s
    inv_rn = 1.0 / (r_n + hh)
    enx, eny, enz = ve * inv_rn, -vn / (r_m + hh), -ve * s / c * inv_rn
    cx, cy, cz = 2.0 * iex + enx, eny, 2.0 * iez + enz
    zx, zy, zz = (iex + enx) * dt, eny * dt, (iez + enz) * dt
    # C(q) db with t = 2 u x db: db + w t + u x t
    tx, ty, tz = (
        2.0 * (qy * dbz - qz * dby),
        2.0 * (qz * dbx - qx * dbz),
        2.0 * (qx * dby - qy * dbx),
    )
    fx = dbx + qw * tx + qy * tz - qz * ty
    fy = dby + qw * ty + qz * tx - qx * tz
    fz = dbz + qw * tz + qx * ty - qy * tx
    fx, fy, fz = (
        fx - 0.5 * (zy * fz - zz * fy),
        fy - 0.5 * (zz * fx - zx * fz),
        fz - 0.5 * (zx * fy - zy * fx),
    )
    nvn = vn + fx - (cy * vd - cz * ve) * dt
    nve = ve + fy - (cz * vn - cx * vd) * dt
    nvd = vd + fz + (g - (cx * ve - cy * vn)) * dt
    # q exp(phi), then exp(-zeta) (series: |zeta| < 1e-5 rad) on the left, normalised
    tw, tx, ty, tz = (
        qw * bw - qx * bx - qy * by - qz * bz,
        qw * bx + qx * bw + qy * bz - qz * by,
        qw * by - qx * bz + qy * bw + qz * bx,
        qw * bz + qx * by - qy * bx + qz * bw,
    )
    t2 = zx * zx + zy * zy + zz * zz
    nw = 1.0 + t2 * (-1.0 / 8.0 + t2 * (1.0 / 384.0))
    k = -(0.5 + t2 * (-1.0 / 48.0 + t2 * (1.0 / 3840.0)))
    nx, ny, nz = k * zx, k * zy, k * zz
    qw, qx, qy, qz = (
        nw * tw - nx * tx - ny * ty - nz * tz,
        nw * tx + nx * tw + ny * tz - nz * ty,
        nw * ty - nx * tz + ny * tw + nz * tx,
        nw * tz + nx * ty - ny * tx + nz * tw,
    )
    inv = jax.lax.rsqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    mn, me, md = 0.5 * (vn + nvn) * dt, 0.5 * (ve + nve) * dt, 0.5 * (vd + nvd) * dt
    out = (qw * inv, qx * inv, qy * inv, qz * inv, nvn, nve, nvd)
    out += (la + mn / (r_m + hh), lo + me / ((r_n + hh) * c), hh - md)
    return out, out


@partial(jax.jit, static_argnames=("block", "trig"))
def exact_pass_over_blocks(imu: pj.Imu, starts, block: int, trig: bool = True):
    """One pass of the exact step for all blocks of ``block`` steps at once (``lax.scan``
    over the steps of a block, vectorised over the blocks), from given block start states.

    The floor of any blocked scheme built on the per-sample step (Picard, Parareal, shooting):
    even with the block starts known, it costs this one pass. ``starts`` holds the ten state
    components at each block's first sample, ``(n_blocks,)`` each. Coning and sculling as in
    the mechanization; the body increment's exponential by its series where every increment
    is below 1e-2 rad (checked by the caller's agreement with the numba loop).
    """
    a, u = imu.dtheta_b[1:], imu.dv_b[1:]
    a_prev = jnp.concatenate([a[:1], a[:-1]])
    u_prev = jnp.concatenate([u[:1], u[:-1]])
    phi = a + jnp.cross(a_prev, a) / 12.0
    dv = u + 0.5 * jnp.cross(a, u) + (jnp.cross(a_prev, u) + jnp.cross(u_prev, a)) / 12.0
    n_blocks = phi.shape[0] // block
    lay = lambda x: x[: n_blocks * block].reshape(n_blocks, block).T  # noqa: E731 (steps, blocks)
    p = tuple(lay(phi[:, i]) for i in range(3))
    t2 = p[0] ** 2 + p[1] ** 2 + p[2] ** 2
    k = 0.5 + t2 * (-1.0 / 48.0 + t2 * (1.0 / 3840.0 + t2 * (-1.0 / 645120.0)))
    b = (1.0 + t2 * (-1.0 / 8.0 + t2 * (1.0 / 384.0 + t2 * (-1.0 / 46080.0))), *(k * c for c in p))
    xs = (lay(jnp.diff(imu.t)), b, tuple(lay(dv[:, i]) for i in range(3)))
    lat0 = starts[7]
    anchor = None if trig else (lat0, jnp.sin(lat0), jnp.cos(lat0))
    _, out = jax.lax.scan(partial(_exact_step, anchor), tuple(starts), xs)
    return out  # ten components, (block, n_blocks) each: the states after each step


def exact_pass_floor(imu: pj.Imu, ref, repeats: int, block: int = 120, trig: bool = True) -> dict:
    """Median wall and CPU seconds of :func:`exact_pass_over_blocks` started from the numba
    loop's own block start states, and its largest difference from that loop (relative to the
    size of each field)."""
    q, v, lat, lon, h = (np.asarray(x) for x in ref)
    first = np.arange(0, len(lat) - 1 - block + 1, block)
    starts = [jnp.asarray(c) for c in (*q[first].T, *v[first].T, lat[first], lon[first], h[first])]
    out = exact_pass_over_blocks(imu, starts, block, trig)
    m = len(first) * block
    got = [np.asarray(c).T.reshape(-1) for c in out]
    want = [*q[1 : m + 1].T, *v[1 : m + 1].T, lat[1 : m + 1], lon[1 : m + 1], h[1 : m + 1]]
    rel = max(
        float(np.max(np.abs(g - w)) / np.max(np.abs(w))) for g, w in zip(got, want, strict=True)
    )
    wall, cpu = median_wall_cpu(lambda: exact_pass_over_blocks(imu, starts, block, trig), repeats)
    return dict(block=block, trig=trig, seconds=wall, cpu_seconds=cpu, max_relative_difference=rel)


def max_relative(a: pj.NavState, ref) -> dict:
    """Largest difference of each field from the reference, relative to the field's size."""
    fields = (a.q_nb, a.v_n, a.lat_rad, a.lon_rad, a.h_m)
    return {
        name: float(np.max(np.abs(np.asarray(x) - r)) / np.max(np.abs(r)))
        for name, x, r in zip(
            ("q_nb", "v_n", "lat_rad", "lon_rad", "h_m"), fields, ref, strict=True
        )
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="small sizes only (smoke run)")
    ap.add_argument("--targets-only", action="store_true", help="the 10-minute comparison only")
    args = ap.parse_args()
    sizes = [10_000, 30_000] if args.quick else [10_000, 100_000, 1_000_000]
    if args.targets_only:
        sizes = []
    batch_sizes = {10_000: 64, 30_000: 8} if args.quick else {10_000: 64, 100_000: 64}
    repeats = 3 if args.quick else 5
    rows = []
    zero = jnp.zeros(3)
    for method in ("sequential", "parallel"):
        single, batch = make_functions(method)
        for n in sizes:
            s0, imu = synthetic_imu(n)
            for kind, fn in single.items():
                argz = (s0, imu) if kind == "forward" else (zero, s0, imu)
                call = partial(fn, *argz)
                compile_s = first_call_time(call) if n == sizes[0] else float("nan")
                sec = median_time(call, repeats if n < 1_000_000 else 2)
                rows.append(
                    dict(
                        method=method,
                        kind=kind,
                        batch=1,
                        samples=n,
                        seconds=sec,
                        samples_per_s=n / sec,
                        compile_s=compile_s,
                        peak_mb=compiled_bytes(fn, *argz) / 2**20,
                    )
                )
                print(
                    f"{method:10s} {kind:15s} batch 1  n={n:8d}  {sec * 1e3:9.2f} ms  "
                    f"{n / sec / 1e6:7.2f} Msamples/s",
                    flush=True,
                )
            b = batch_sizes.get(n)
            if b is None:
                continue
            s0b, imub = tile_batch(s0, b), tile_batch(imu, b)
            for kind, fn in batch.items():
                if kind == "value_and_grad" and n > 10_000:
                    # 64 x 1e5 samples of reverse-mode residuals: several GB; measured at 1e4.
                    continue
                argz = (s0b, imub) if kind == "forward" else (zero, s0b, imub)
                call = partial(fn, *argz)
                sec = median_time(call, max(2, repeats - 2))
                rows.append(
                    dict(
                        method=method,
                        kind=kind,
                        batch=b,
                        samples=n,
                        seconds=sec,
                        samples_per_s=b * n / sec,
                        compile_s=float("nan"),
                        peak_mb=compiled_bytes(fn, *argz) / 2**20,
                    )
                )
                print(
                    f"{method:10s} {kind:15s} batch {b:2d} n={n:8d}  {sec * 1e3:9.2f} ms  "
                    f"{b * n / sec / 1e6:7.2f} Msamples/s",
                    flush=True,
                )

    # The targets, on one 10-minute trajectory (120,000 samples), measured in this process.
    n10 = 120_000
    s0, imu = synthetic_imu(n10)
    first_cold, first_cold_cpu = first_call_fresh_process()
    entry_cold, entry_cold_cpu = first_call_fresh_process(entry="mechanize")
    print(
        f"first call, fresh process, no cache: jax.jit(strapdown) {first_cold:.2f} s "
        f"({first_cold_cpu:.2f} CPU s), pj.mechanize {entry_cold:.2f} s ({entry_cold_cpu:.2f})"
    )
    with tempfile.TemporaryDirectory() as cache:
        first_call_fresh_process(cache)  # fills the cache
        first_warm = first_call_fresh_process(cache)
    load_start = os.getloadavg()
    seq, _ = make_functions("sequential")
    par, _ = make_functions("parallel")
    par_fwd_grad = forward_mode_value_and_grad("parallel")
    compile_cpu = {
        "parallel forward": lower_compile_cpu(par["forward"], s0, imu),
        "parallel value_and_grad": lower_compile_cpu(par["value_and_grad"], zero, s0, imu),
        "parallel forward-mode value and gradient": lower_compile_cpu(par_fwd_grad, zero, s0, imu),
        "sequential forward": lower_compile_cpu(seq["forward"], s0, imu),
    }
    print("trace/lower and compile, CPU seconds:", json.dumps(compile_cpu, indent=1))
    t_seq, c_seq = median_wall_cpu(lambda: seq["forward"](s0, imu), repeats)
    t_par, c_par = median_wall_cpu(lambda: par["forward"](s0, imu), repeats)
    t_grad, c_grad = median_wall_cpu(lambda: par["value_and_grad"](zero, s0, imu), repeats)
    t_fgrad, c_fgrad = median_wall_cpu(lambda: par_fwd_grad(zero, s0, imu), repeats)
    t_seq_grad, c_seq_grad = median_wall_cpu(lambda: seq["value_and_grad"](zero, s0, imu), repeats)
    ref = numba_reference(s0, imu, repeats)
    agreement, floor = {}, None
    if ref is not None:
        ref_traj, (t_numba, c_numba) = ref
        agreement = {
            m: max_relative(pj.mechanize(s0, imu, method=m), ref_traj)
            for m in ("sequential", "parallel")
        }
        print("max relative difference from the numba loop:", json.dumps(agreement, indent=1))
        floor = [exact_pass_floor(imu, ref_traj, repeats, trig=trig) for trig in (True, False)]
        for f in floor:
            f["cpu_seconds_over_numba"] = f["cpu_seconds"] / c_numba
        print("one exact pass vectorised over blocks (floor):", json.dumps(floor, indent=1))
    for method, kind, sec, cpu in (
        ("sequential", "forward", t_seq, c_seq),
        ("parallel", "forward", t_par, c_par),
        ("sequential", "value_and_grad", t_seq_grad, c_seq_grad),
        ("parallel", "value_and_grad", t_grad, c_grad),
        ("parallel", "forward-mode value and gradient (3 jvp)", t_fgrad, c_fgrad),
        *((("numba", "forward", t_numba, c_numba),) if ref is not None else ()),
        *(
            (
                f"exact pass over blocks{'' if f['trig'] else ', no trig'}",
                "forward",
                f["seconds"],
                f["cpu_seconds"],
            )
            for f in (floor if ref is not None else ())
        ),
    ):
        rows.append(
            dict(
                method=method,
                kind=kind,
                batch=1,
                samples=n10,
                seconds=sec,
                cpu_seconds=cpu,
                samples_per_s=n10 / sec,
            )
        )
    print()
    print_table(
        rows,
        [
            "method",
            "kind",
            "batch",
            "samples",
            "seconds",
            "cpu_seconds",
            "samples_per_s",
            "compile_s",
            "peak_mb",
        ],
    )
    targets = [
        target(
            "parallel forward, one 10-min 200 Hz trajectory",
            n10 / t_par / 1e6,
            5.0,
            "Msamples/s",
            False,
        ),
        target("parallel speed-up over sequential (10 min)", t_seq / t_par, 10.0, "x", False),
        target(
            "value_and_grad time / forward time (parallel, 10 min)", t_grad / t_par, 4.0, "x", True
        ),
        target(
            "value_and_grad CPU / forward CPU (parallel, 10 min)", c_grad / c_par, 4.0, "x", True
        ),
        target(
            "forward-mode value and gradient (3 jvp, as the fits' jacfwd) CPU / forward CPU",
            c_fgrad / c_par,
            4.0,
            "x",
            True,
        ),
        target(
            "first call, fresh process, no compilation cache (pj.mechanize, parallel, 10 min)",
            entry_cold,
            2.0,
            "s",
            True,
        ),
        target(
            "first call, fresh process, no cache, CPU seconds (pj.mechanize, all threads)",
            entry_cold_cpu,
            2.0,
            "s",
            True,
        ),
        target(
            "first call, fresh process, no compilation cache (a user's jax.jit of strapdown)",
            first_cold,
            2.0,
            "s",
            True,
        ),
        target(
            "first call, fresh process, no cache, CPU seconds (jax.jit of strapdown)",
            first_cold_cpu,
            2.0,
            "s",
            True,
        ),
    ]
    if ref is not None:
        targets += [
            target(
                "parallel forward speed / numba loop (10 min)", t_numba / t_par, 1.0, "x", False
            ),
            target(
                "sequential forward speed / numba loop (10 min)", t_numba / t_seq, 1.0, "x", False
            ),
            target(
                "parallel forward speed / numba loop, CPU seconds (10 min)",
                c_numba / c_par,
                1.0,
                "x",
                False,
            ),
            target(
                "sequential forward speed / numba loop, CPU seconds (10 min)",
                c_numba / c_seq,
                1.0,
                "x",
                False,
            ),
            target(
                "parallel trajectory vs numba loop, max relative difference",
                max(agreement["parallel"].values()),
                1e-8,
                "",
                True,
            ),
        ]
    write_results(
        __file__,
        targets,
        first_call_with_warm_cache_wall_cpu_s=first_warm,
        numba_agreement=agreement,
        exact_pass_floor=floor,
        compile_cpu_10min=compile_cpu,
        machine_note="shared 2-core machine (other jobs running): medians of repeats; "
        "wall and CPU seconds (all threads of this process) in the same process",
        load_average_start_end=[load_start, os.getloadavg()],
        rows=rows,
        peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    )


if __name__ == "__main__":
    main()
