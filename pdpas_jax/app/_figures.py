"""The drop's figures as PNG files: the PDPAS paper's (Tiaden and Yakimenko 2008, Section V,
Figures 16-23) velocity with GPS and truth (Fig. 16-17), the zoom on the span before GPS
acquisition (Fig. 18), position (Fig. 19), Euler angles of each method (Fig. 20) and their
difference (Fig. 23), velocity and position errors (Fig. 21-22), plus attitude errors and the
reported uncertainty, which the paper does not have. Time runs in seconds since first motion;
the events are vertical lines and the span without GPS is shaded.

Every line is drawn from its min/max-decimated series (`pdpas_jax.app._plotting`: at most
`MAX_POINTS` points, what a screen shows), so a 10-minute drop draws as fast as a 1-minute one.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import jax
import numpy as np
import pandas as pd

if TYPE_CHECKING:  # imported where a figure is made (see `_plotting`)
    from matplotlib.figure import Figure

from .._core.earth import geodetic_to_ned
from . import _executables, _figure_workers
from ._analysis import QUANTITIES, SIGMA_COLUMNS
from ._html import finite as _finite
from ._plotting import EVENT_STYLES as _EVENTS
from ._plotting import (
    MAX_POINTS,
    canvas_figure,
    few_ticks,
    figure_legend,
    finish_saves,
    grid,
    grid_box,
    minmax_indices,
    plot_line,
    save_figure,
    shared_pool,
)
from ._records import FIX_BUCKET

__all__ = ["CAPTIONS", "write_figures", "descent_plan_figure", "warm_figures"]

_METHOD_COLOURS = {"paper": "tab:blue", "best": "tab:red"}
_OTHER_COLOURS = ("tab:green", "tab:orange", "tab:cyan", "tab:olive", "tab:pink", "tab:gray")

#: Figure file stem -> caption (``uncertainty_<method>`` figures share one).
CAPTIONS: dict[str, str] = {
    "velocity": "NED velocity components and total speed of each method against the payload GPS "
    "and the reference (truth, or KTM differentiated): the paper's Figures 16-17. Before exit the "
    "GPS tracks the aircraft's re-broadcast signal.",
    "velocity_zoom": "The same velocity, zoomed on exit to 10 s after GPS acquisition: the span "
    "where the INS runs on the IMU alone and the error is largest (paper Figure 18).",
    "position": "Tangent-plane position (north, east, height above the origin) against time and "
    "a map view (east vs north) of each method, GPS and the reference (paper Figure 19).",
    "euler": "Euler angles (roll, pitch, yaw; 3-2-1) of each method, and the truth where the "
    "drop has one (paper Figure 20).",
    "euler_difference": "Euler-angle difference of each method from the first one: how much the "
    "Euler updates and the backward solution change the attitude (paper Figure 23).",
    "velocity_error": "Velocity error against truth, per axis and its norm, for each method; "
    "the span without GPS is shaded (paper Figure 21).",
    "position_error": "Position error against the reference per axis and horizontally, for each "
    "method; the span without GPS is shaded (paper Figure 22).",
    "attitude_error": "Attitude error against truth (roll, pitch, yaw and the total rotation "
    "angle) for each method; the span without GPS is shaded.",
    "uncertainty": "Errors of one method against the reference (lines) inside its own reported "
    "±2σ band (shaded): an honest uncertainty holds about 95% of the error inside the band.",
}


#: Axes titles at the top of the axes (a stated ``y`` turns off Matplotlib's automatic title
#: placement, which measures every tick label of the axes again at each draw to find the top;
#: no figure here has x tick labels on top, so the title sits where it would anyway).
_TITLE_Y = 1.0

_geodetic_to_ned = jax.jit(geodetic_to_ned)  # one program, not ~20 eager operations per run


def _fixes_ned(lat_rad: np.ndarray, lon_rad: np.ndarray, h_m: np.ndarray, origin) -> np.ndarray:
    """(N, 3) tangent-plane NED of the fixes, m: `geodetic_to_ned` compiled once, for
    `FIX_BUCKET` fixes, and run on each block of `FIX_BUCKET` (the inputs padded with their
    last fix), not compiled once per fix count or bucket count (each was a new compilation,
    ~0.2 s CPU, in a fresh process: a 10-minute drop's 3,000 fixes, a target's one point)."""
    n = lat_rad.size
    size = max(FIX_BUCKET, -(-n // FIX_BUCKET) * FIX_BUCKET)
    pad = [np.pad(np.asarray(x, np.float64), (0, size - n), mode="edge")
           for x in (lat_rad, lon_rad, h_m)]  # fmt: skip
    # a stored executable (issue 14): a warm process neither traces nor lowers it
    origin = tuple(np.float64(x) for x in origin)
    blocks = [
        np.asarray(
            _executables.call(
                "figures_fixes_ned",
                _geodetic_to_ned,
                *(x[i : i + FIX_BUCKET] for x in pad),
                origin,
            )
        )
        for i in range(0, size, FIX_BUCKET)
    ]
    return np.concatenate(blocks)[:n]


def _colour(method: str, i: int) -> str:
    return _METHOD_COLOURS.get(method, _OTHER_COLOURS[i % len(_OTHER_COLOURS)])


def _window(df: pd.DataFrame | None, a: float, b: float) -> pd.DataFrame | None:
    """Rows of ``df`` with ``a <= t <= b`` (a slice, not a copy, when ``t`` is sorted); None
    when there are none. The lines drawn from them are decimated by `plot_line`."""
    if df is None or "t" not in df.columns:
        return None
    t = df["t"].to_numpy(dtype=np.float64)
    if t.size > 1 and bool(np.all(t[1:] >= t[:-1])):
        i0, i1 = np.searchsorted(t, a, "left"), np.searchsorted(t, b, "right")
        out = df.iloc[i0:i1]
    else:
        out = df.loc[(t >= a) & (t <= b)]
    return out if len(out) else None


def _break_wraps(y: np.ndarray) -> np.ndarray:
    """NaN after each jump of more than 180 deg, so that a wrapped yaw is not drawn across."""
    y = np.asarray(y, dtype=np.float64).copy()
    if y.size > 1:
        y[1:][np.abs(np.diff(y)) > 180.0] = np.nan
    return y


class _Context:
    """What every figure needs: the time origin, events, outage spans, the references and the
    figures of each layout (the process's `FigurePool`: the figures of one layout are drawn on
    one `Figure`)."""

    def __init__(self, solutions, drop, events):
        self.figures = shared_pool()
        fm = events.get("first_motion")
        if fm is None and drop is not None:
            fm = drop.settings.first_motion
        self.t0 = float(fm) if fm is not None else 0.0
        self.events = {
            k: float(events[k]) - self.t0 for k in _EVENTS if _finite(events.get(k)) is not None
        }
        t_end = [float(df["t"].max()) for df in solutions.values() if len(df)]
        self.t_start = self.t0 - 2.0
        self.t_end = max(t_end) if t_end else _finite(events.get("end")) or self.t0 + 60.0
        self.outages = self._outages(drop, events)
        self.gps = self._gps(drop)
        self.ref, self.ref_label = self._reference(drop)

    def _outages(self, drop, events) -> list[tuple[float, float]]:
        """Spans without GPS (s since first motion): exit to acquisition, and later gaps > 2 s."""
        spans = []
        ex, acq = _finite(events.get("exit")), _finite(events.get("gps_acquired"))
        if ex is not None and acq is not None and acq > ex:
            spans.append((ex, acq))
        if drop is not None and drop.gps is not None and len(drop.gps) > 1:
            t = drop.gps["t"].to_numpy(dtype=np.float64)
            after = acq if acq is not None else (ex if ex is not None else -np.inf)
            for i in np.nonzero(np.diff(t) > 2.0)[0]:
                if t[i] >= after:
                    spans.append((float(t[i]), float(t[i + 1])))
        return [(a - self.t0, b - self.t0) for a, b in spans]

    def _gps(self, drop) -> pd.DataFrame | None:
        if drop is None or drop.gps is None or not len(drop.gps):
            return None
        gps = drop.gps.copy()
        o = drop.settings.origin
        r = _fixes_ned(
            np.deg2rad(gps["lat_deg"].to_numpy(dtype=np.float64)),
            np.deg2rad(gps["lon_deg"].to_numpy(dtype=np.float64)),
            gps["h_m"].to_numpy(dtype=np.float64),
            (math.radians(o.lat_deg), math.radians(o.lon_deg), o.h_m),
        )
        gps["n"], gps["e"], gps["d"] = r.T
        return gps

    def _reference(self, drop) -> tuple[pd.DataFrame | None, str]:
        if drop is None:
            return None, ""
        if drop.truth is not None and len(drop.truth):
            return drop.truth, "truth"
        if drop.ktm is not None and len(drop.ktm) > 2:
            ktm = drop.ktm.copy()
            t = ktm["t"].to_numpy(dtype=np.float64)
            for p, v in (("n", "vn"), ("e", "ve"), ("d", "vd")):
                ktm[v] = np.gradient(ktm[p].to_numpy(dtype=np.float64), t)
            return ktm, "KTM"
        return None, ""

    def __getstate__(self) -> dict:
        # sent to a figure worker (`_figure_workers`) without the pool: it draws on its own
        return {k: v for k, v in self.__dict__.items() if k != "figures"}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.figures = shared_pool()

    def since(self, df: pd.DataFrame) -> np.ndarray:
        return df["t"].to_numpy(dtype=np.float64) - self.t0


def _vline(ax, x: float, **kw: Any):
    """``ax.axvline(x, **kw)`` as Matplotlib draws it, a line across the axes' height, added
    as a plain artist: neither axvline's look at the view limits (which autoscales every panel
    sharing x again, on each of a figure's ~20 event lines) nor `add_line`'s update of the
    data limits (x only, for a line in axes-height coordinates). Every figure sets its x
    limits afterwards, so the limits (and the pixels) are the same."""
    from matplotlib.lines import Line2D

    trans = ax.get_xaxis_transform(which="grid")
    return ax.add_artist(Line2D([x, x], [0.0, 1.0], transform=trans, **kw))


def _vspan(ax, a: float, b: float, **kw: Any):
    """``ax.axvspan(a, b, **kw)`` as Matplotlib draws it, added as a plain artist like
    `_vline` (axvspan keeps the y data limits as they were and x is set by every figure)."""
    from matplotlib.patches import Rectangle

    rect = Rectangle((a, 0.0), b - a, 1.0, transform=ax.get_xaxis_transform(which="grid"), **kw)
    return ax.add_artist(rect)


def _decorate(ax, ctx: _Context, ylabel: str, shade: bool = False) -> None:
    for k, x in ctx.events.items():
        label, colour, style = _EVENTS[k]
        _vline(ax, x, color=colour, ls=style, lw=1.0, label=label)
    if shade:
        for i, (a, b) in enumerate(ctx.outages):
            _vspan(ax, a, b, color="0.85", alpha=0.6, lw=0, label="no GPS" if i == 0 else None)
    ax.set_ylabel(ylabel)
    grid(ax)


def _finish(fig: Figure, axes, title: str, path: Path) -> Path:
    fig.suptitle(title, fontsize=12)
    handles, labels, seen = [], [], set()
    for ax in np.ravel(axes):
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if lab not in seen and not lab.startswith("_"):
                seen.add(lab)
                handles.append(h)
                labels.append(lab)
    if handles:
        figure_legend(fig, handles, labels)
    for ax in np.ravel(axes):
        spec = ax.get_subplotspec()
        if spec is not None and spec.is_last_row() and not ax.get_xlabel():
            ax.set_xlabel("time since first motion, s")
    return save_figure(fig, path, background=True)  # on disk at `finish_saves`


def _velocity_figure(ctx, solutions, a, b, title, path) -> Path:
    fig, axes = ctx.figures.new(4)
    axes = axes[:, 0]
    comps = (
        ("vn", "north velocity, m/s"),
        ("ve", "east velocity, m/s"),
        ("vd", "down velocity, m/s"),
    )
    for i, (name, df) in enumerate(solutions.items()):
        w = _window(df, a + ctx.t0, b + ctx.t0)
        if w is None:
            continue
        ts, c = ctx.since(w), _colour(name, i)
        v = w[["vn", "ve", "vd"]].to_numpy(dtype=np.float64)
        for ax, k in zip(axes[:3], range(3), strict=True):
            plot_line(ax, ts, v[:, k], color=c, lw=1.2, label=name)
        plot_line(axes[3], ts, np.linalg.norm(v, axis=1), color=c, lw=1.2, label=name)
    for df, label, style in ((ctx.gps, "GPS", "gps"), (ctx.ref, ctx.ref_label, "ref")):
        w = _window(df, a + ctx.t0, b + ctx.t0)
        if w is None or not all(c in w.columns for c in ("vn", "ve", "vd")):
            continue
        ts = ctx.since(w)
        v = w[["vn", "ve", "vd"]].to_numpy(dtype=np.float64)
        kw = (
            dict(color="0.45", ls="none", marker=".", ms=3)
            if style == "gps"
            else dict(color="k", ls="--", lw=1.0)
        )
        for k in range(3):
            plot_line(axes[k], ts, v[:, k], label=label, **kw)
        plot_line(axes[3], ts, np.linalg.norm(v, axis=1), label=label, **kw)
    for ax, (_, lab) in zip(axes[:3], comps, strict=True):
        _decorate(ax, ctx, lab, shade=True)
    _decorate(axes[3], ctx, "total speed, m/s", shade=True)
    axes[0].set_xlim(a, b)
    return _finish(fig, axes, title, path)


def _position_layout():
    """Three time panels sharing x beside a map panel."""
    size = (13.0, 8.5)
    fig = canvas_figure(size)
    gs = fig.add_gridspec(3, 2, width_ratios=(1.5, 1.0), **grid_box(size, wspace=0.2))
    axes = [fig.add_subplot(gs[0, 0])]
    axes += [fig.add_subplot(gs[i, 0], sharex=axes[0]) for i in (1, 2)]
    ax_map = fig.add_subplot(gs[:, 1])
    for ax in (*axes, ax_map):
        few_ticks(ax)
    return fig, (tuple(axes), ax_map)


def _position_figure(ctx, solutions, path) -> Path:
    fig, (axes, ax_map) = ctx.figures.layout(("position",), _position_layout)
    axes = list(axes)
    sources = [
        (n, df, dict(color=_colour(n, i), lw=1.2)) for i, (n, df) in enumerate(solutions.items())
    ]
    if ctx.gps is not None:
        sources.append(("GPS", ctx.gps, dict(color="0.45", ls="none", marker=".", ms=3)))
    if ctx.ref is not None:
        sources.append((ctx.ref_label, ctx.ref, dict(color="k", ls="--", lw=1.0)))
    for label, df, kw in sources:
        w = _window(df, ctx.t_start, ctx.t_end)
        if w is None or not all(c in w.columns for c in ("n", "e", "d")):
            continue
        ts = ctx.since(w)
        n, e, d = (w[c].to_numpy(dtype=np.float64) for c in ("n", "e", "d"))
        for ax, y in zip(axes, (n, e, -d), strict=True):
            plot_line(ax, ts, y, label=label, **kw)
        i = np.union1d(minmax_indices(n, MAX_POINTS // 2), minmax_indices(e, MAX_POINTS // 2))
        ax_map.plot(e[i], n[i], label=label, **kw)
    for ax, lab in zip(axes, ("north, m", "east, m", "height above origin (-d), m"), strict=True):
        _decorate(ax, ctx, lab, shade=True)
    axes[0].set_xlim(ctx.t_start - ctx.t0, ctx.t_end - ctx.t0)
    axes[2].set_xlabel("time since first motion, s")
    # Mark the events on the map along the first solution.
    if solutions:
        first = next(iter(solutions.values()))
        t = first["t"].to_numpy(dtype=np.float64)
        for k, x in ctx.events.items():
            tx = x + ctx.t0
            if len(t) and t[0] <= tx <= t[-1]:
                label, colour, _ = _EVENTS[k]
                en = [np.interp(tx, t, first[c].to_numpy(dtype=np.float64)) for c in ("e", "n")]
                ax_map.plot(*en, marker="o", color=colour, ms=7, ls="none")
                ax_map.annotate(label, en, textcoords="offset points", xytext=(5, 5), fontsize=8)
    ax_map.set_xlabel("east, m")
    ax_map.set_ylabel("north, m")
    ax_map.set_title("map view (origin: DZ point)", fontsize=10, y=_TITLE_Y)
    ax_map.set_aspect("equal", adjustable="datalim")
    grid(ax_map)
    return _finish(fig, axes + [ax_map], "Position in the local tangent plane", path)


def _euler_figure(ctx, solutions, path, difference: bool = False) -> Path | None:
    names = ("roll_deg", "pitch_deg", "yaw_deg")
    fig, axes = ctx.figures.new(3)
    axes = axes[:, 0]
    items = list(solutions.items())
    base = items[0][1] if difference else None
    for i, (name, df) in enumerate(items):
        if difference and i == 0:
            continue
        w = _window(df, ctx.t_start, ctx.t_end)
        if w is None or not all(c in w.columns for c in names):
            continue
        ts = ctx.since(w)
        for ax, c in zip(axes, names, strict=True):
            y = w[c].to_numpy(dtype=np.float64)
            if difference:
                tb = base["t"].to_numpy(dtype=np.float64)
                yb = np.interp(w["t"], tb, np.unwrap(base[c].to_numpy(np.float64), period=360.0))
                y = (y - yb + 180.0) % 360.0 - 180.0
            else:
                y = _break_wraps(y) if c == "yaw_deg" else y
            label = f"{name} - {items[0][0]}" if difference else name
            plot_line(ax, ts, y, color=_colour(name, i), lw=1.2, label=label)
    if not difference and ctx.ref is not None and all(c in ctx.ref.columns for c in names):
        w = _window(ctx.ref, ctx.t_start, ctx.t_end)
        if w is not None:
            for ax, c in zip(axes, names, strict=True):
                y = w[c].to_numpy(dtype=np.float64)
                y = _break_wraps(y) if c == "yaw_deg" else y
                plot_line(ax, ctx.since(w), y, color="k", ls="--", lw=1.0, label=ctx.ref_label)
    unit = " difference, deg" if difference else ", deg"
    for ax, lab in zip(axes, ("roll", "pitch", "yaw"), strict=True):
        _decorate(ax, ctx, lab + unit, shade=difference)
    axes[0].set_xlim(ctx.t_start - ctx.t0, ctx.t_end - ctx.t0)
    title = (
        f"Euler-angle difference from '{items[0][0]}'"
        if difference
        else "Euler angles (3-2-1: roll, pitch, yaw)"
    )
    return _finish(fig, axes, title, path)


def _error_figure(ctx, errors, quantities, title, path) -> Path | None:
    """One panel per quantity present in any method's error series; None if none is."""
    series = {m: e.get("series") for m, e in errors.items()}
    series = {m: s for m, s in series.items() if isinstance(s, pd.DataFrame) and len(s)}
    qs = [q for q in quantities if any(q in s.columns for s in series.values())]
    if not qs:
        return None
    fig, axes = ctx.figures.new(len(qs))
    axes = axes[:, 0]
    for i, (m, s) in enumerate(series.items()):
        w = _window(s, ctx.t_start, ctx.t_end)
        if w is None:
            continue
        for ax, q in zip(axes, qs, strict=True):
            if q in w.columns:
                plot_line(ax, ctx.since(w), w[q], color=_colour(m, i), lw=1.1, label=m)
    for ax, q in zip(axes, qs, strict=True):
        label, unit = QUANTITIES[q]
        _decorate(ax, ctx, f"{label}, {unit}", shade=True)
        ax.axhline(0.0, color="0.3", lw=0.6)
    axes[0].set_xlim(ctx.t_start - ctx.t0, ctx.t_end - ctx.t0)
    return _finish(fig, axes, title, path)


def _uncertainty_figure(ctx, name, df, error, path) -> Path | None:
    qs = [q for q, s in SIGMA_COLUMNS.items() if s in df.columns]
    if not qs:
        return None
    fig, axes = ctx.figures.new(3, 3, size=(14.0, 9.0), hspace=0.3, wspace=0.3)
    w = _window(df, ctx.t_start, ctx.t_end)
    s = error.get("series") if error else None
    ws = _window(s, ctx.t_start, ctx.t_end) if isinstance(s, pd.DataFrame) else None
    for ax, q in zip(axes.ravel(), SIGMA_COLUMNS, strict=True):
        label, unit = QUANTITIES[q]
        if q in qs and w is not None:
            sig = w[SIGMA_COLUMNS[q]].to_numpy(dtype=np.float64)
            i = minmax_indices(sig)
            ax.fill_between(
                ctx.since(w)[i],
                -2 * sig[i],
                2 * sig[i],
                color="tab:blue",
                alpha=0.25,
                lw=0,
                label="reported ±2σ",
            )
        if ws is not None and q in ws.columns:
            plot_line(ax, ctx.since(ws), ws[q], color="k", lw=0.9, label="error")
        _decorate(ax, ctx, f"{label}, {unit}", shade=True)
        ax.set_title(label, fontsize=9, y=_TITLE_Y)
    axes[0, 0].set_xlim(ctx.t_start - ctx.t0, ctx.t_end - ctx.t0)
    return _finish(fig, axes, f"'{name}': errors inside the reported uncertainty", path)


def write_figures(
    out_dir: str | Path,
    solutions: Mapping[str, pd.DataFrame],
    drop: Any,
    events: Mapping[str, Any],
    errors: Mapping[str, Mapping[str, Any]] | None = None,
) -> list[Path]:
    """Draw the drop's figures as PNG files (paper Figures 16-23 and the uncertainty).

    Args:
        out_dir: folder for the PNGs (created if needed).
        solutions: method name (``"paper"``, ``"best"``, ...) -> trajectory table (the contract's
            columns, ``t`` s relative to the drop's epoch; ``sigma_*`` where given).
        drop: the `Drop` (its ``gps``, ``truth`` or ``ktm`` and ``settings.origin`` are drawn as
            references), or None.
        events: ``first_motion``, ``exit``, ``gps_acquired``, ``impact`` (s, relative; None if not
            detected); the time axis starts at first motion.
        errors: method -> `error_analysis` result with its ``series``, or None.

    Returns:
        The paths written, in reading order; their stems are keys of `CAPTIONS` (or
        ``uncertainty_<method>``).
    """
    return draw_figure_jobs(figure_jobs(out_dir, solutions, drop, events, errors))[0]


def figure_jobs(out_dir, solutions, drop, events, errors=None) -> list[tuple[str, tuple, float]]:
    """`write_figures`'s figures as jobs ``(function, arguments, weight)``, in reading order:
    each drawn by `run_figure_jobs` here or in a figure worker (`_figure_workers`); the weight
    is the figure's number of panels (its drawing time is about proportional). What needs JAX
    (the GPS fixes' tangent-plane position) is computed here, not in the jobs."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    solutions = {k: v for k, v in solutions.items() if v is not None and len(v)}
    ctx = _Context(solutions, drop, dict(events))
    errors = {k: v for k, v in (errors or {}).items() if v}
    jobs: list[tuple[str, tuple, float]] = []
    span = (ctx.t_start - ctx.t0, ctx.t_end - ctx.t0)
    title = "Velocity (NED) and total speed"
    jobs.append(("velocity", (ctx, solutions, *span, title, out / "velocity.png"), 4))
    ex, acq = ctx.events.get("exit"), ctx.events.get("gps_acquired")
    if ex is not None:
        b = acq + 10.0 if acq is not None and acq > ex else ex + 40.0
        title = "Velocity from exit to GPS acquisition + 10 s (IMU only)"
        args = (ctx, solutions, ex - 3.0, min(b, span[1]), title, out / "velocity_zoom.png")
        jobs.append(("velocity", args, 4))
    jobs.append(("position", (ctx, solutions, out / "position.png"), 4))
    if solutions:
        jobs.append(("euler", (ctx, solutions, out / "euler.png"), 3))
    if len(solutions) > 1:
        jobs.append(("euler", (ctx, solutions, out / "euler_difference.png", True), 3))
    if errors:
        series = {m: {"series": e.get("series")} for m, e in errors.items()}  # what is drawn
        vel = ("vel_n_m_s", "vel_e_m_s", "vel_d_m_s", "vel_norm_m_s")
        pos = ("pos_n_m", "pos_e_m", "pos_d_m", "pos_horiz_m")
        att = ("roll_deg", "pitch_deg", "yaw_deg", "att_deg")
        for qs, title, stem in (
            (vel, "Velocity error (solution - truth)", "velocity_error"),
            (pos, "Position error (solution - reference)", "position_error"),
            (att, "Attitude error (solution - truth)", "attitude_error"),
        ):
            jobs.append(("error", (ctx, series, qs, title, out / f"{stem}.png"), 4))
    for name, df in solutions.items():
        safe = "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in name)
        err = errors.get(name)
        err = {"series": err.get("series")} if err else None
        path = out / f"uncertainty_{safe}.png"
        jobs.append(("uncertainty", (ctx, name, df, err, path), 9))
    return jobs


def run_figure_jobs(jobs: Sequence[tuple[str, tuple]]) -> list[Path | None]:
    """Draw ``(function, arguments)`` jobs of `figure_jobs` one after the other on this
    process's figure pool; every PNG is on disk when it returns. A job's path is None where it
    drew nothing (no such quantity)."""
    order = iter(range(len(jobs)))
    drawn = run_claimed(jobs, lambda: next(order, None))
    return [drawn[i] for i in range(len(jobs))]


def run_claimed(jobs: Sequence[tuple[str, tuple]], claim: Callable[[], int | None]) -> dict:
    """Draw the jobs of `figure_jobs` (``(function, arguments)``) whose indices ``claim()``
    hands out, until it gives None, on this process's figure pool; ``{index: path}`` (None
    where a job drew nothing), every PNG on disk when it returns (`_figure_workers`)."""
    out: dict[int, Path | None] = {}
    with shared_pool().lock:
        try:
            while (i := claim()) is not None:
                name, args = jobs[i]
                out[i] = _JOBS[name](*args)
        finally:
            finish_saves()
    return out


def draw_figure_jobs(jobs, meanwhile: Callable[[], Any] | None = None) -> tuple[list[Path], Any]:
    """Draw ``jobs`` (`figure_jobs`) in the process's figure workers where it has them
    (`_figure_workers.active`), else here, while ``meanwhile()`` runs (after them, here);
    returns ``(the paths drawn, in reading order, meanwhile's value)``."""
    meanwhile = meanwhile or (lambda: None)
    workers = _figure_workers.active()
    if workers is not None and len(workers):
        paths, value = workers.draw(jobs, meanwhile)
    else:
        paths = run_figure_jobs([job[:2] for job in jobs])
        value = meanwhile()
    return [p for p in paths if p is not None], value


#: `figure_jobs`'s function names
_JOBS: dict[str, Callable[..., Path | None]] = {
    "velocity": _velocity_figure,
    "position": _position_figure,
    "euler": _euler_figure,
    "error": _error_figure,
    "uncertainty": _uncertainty_figure,
}

CAPTIONS["descent_plan"] = (
    "Plan view of the descent (exit to impact) in the local tangent plane of the origin: the "
    "solution's ground track, the exit, opening and impact points, and the target with its "
    "scoring rings where the drop has one."
)


def descent_plan_figure(
    path: str | Path,
    traj: pd.DataFrame,
    events: Mapping[str, Any],
    impact: Mapping[str, Any] | None,
    target: Any,
    origin: tuple[float, float, float],
) -> Path | None:
    """The plan view of the descent (``descent_plan.png``): north against east, m.

    Args:
        path: the PNG to write.
        traj: the primary solution (``t`` relative, ``n``, ``e`` columns; tangent plane at
            ``origin``).
        events: ``exit``, ``opening_shock``, ``impact`` (relative s; None if not detected).
        impact: `pdpas_jax.app._impact.impact_point`'s dict (its ``n``, ``e``, miss), or None.
        target: the resolved target (`pdpas_jax.app._coords.Target`: ``lat_deg``,
            ``lon_deg``, ``radius_m``), or None.
        origin: ``(lat_deg, lon_deg, h_m)`` of the tangent plane.

    Returns:
        The path, or None when the trajectory has no sample in the descent.
    """
    t = traj["t"].to_numpy(dtype=np.float64)
    a = _finite(events.get("exit"))
    b = _finite(events.get("impact"))
    a = t[0] if a is None else a
    b = t[-1] if b is None else b
    w = _window(traj, a, b)
    if w is None or len(w) < 2:
        return None
    pool = shared_pool()
    with pool.lock:
        fig, ax = pool.layout(("descent_plan",), _plan_layout)
        try:
            return _plan(fig, ax, path, w, t, traj, events, impact, target, origin)
        finally:
            finish_saves()


def _plan_layout():
    size = (8.5, 8.5)
    fig = canvas_figure(size)
    ax = fig.add_subplot(1, 1, 1)
    fig.subplots_adjust(**{k: v for k, v in grid_box(size).items() if "space" not in k})
    few_ticks(ax)
    return fig, ax


def _plan(fig, ax, path, w, t, traj, events, impact, target, origin) -> Path:
    """Draw the plan view of window ``w`` of ``traj`` on the pooled ``fig`` / ``ax``."""
    n, e = (w[c].to_numpy(dtype=np.float64) for c in ("n", "e"))
    i = np.union1d(minmax_indices(n, MAX_POINTS // 2), minmax_indices(e, MAX_POINTS // 2))
    ax.plot(e[i], n[i], color="tab:red", lw=1.4, label="ground track (solution)")
    for key, label, colour in (
        ("exit", "exit", "tab:green"),
        ("opening_shock", "opening shock", "tab:orange"),
    ):
        te = _finite(events.get(key))
        if te is not None and t[0] <= te <= t[-1]:
            en = [float(np.interp(te, t, traj[c].to_numpy(dtype=np.float64))) for c in ("e", "n")]
            ax.plot(*en, marker="o", color=colour, ms=7, ls="none", label=label)
    if impact is not None:
        ax.plot(impact["e"], impact["n"], marker="X", color="tab:brown", ms=10, ls="none",
                label="impact")  # fmt: skip
    if target is not None:
        o = (math.radians(origin[0]), math.radians(origin[1]), origin[2])
        r = _fixes_ned(  # the fixes' program (a scalar call would compile another)
            np.array([math.radians(target.lat_deg)]),
            np.array([math.radians(target.lon_deg)]),
            np.array([origin[2]]),
            o,
        )[0]
        tn, te_ = float(r[0]), float(r[1])
        ax.plot(te_, tn, marker="+", color="k", ms=14, mew=2, ls="none", label="target")
        az = np.linspace(0.0, 2 * np.pi, 181)
        for k, radius in enumerate(target.radius_m):
            ax.plot(te_ + radius * np.sin(az), tn + radius * np.cos(az), color="tab:green",
                    lw=1.0, ls="--", label="target rings" if k == 0 else None)  # fmt: skip
            ax.annotate(f"{radius:g} m", (te_, tn + radius), fontsize=8, color="tab:green")
        if impact is not None and impact.get("miss_distance_m") is not None:
            ax.set_title(
                f"miss {impact['miss_distance_m']:.1f} m at {impact['miss_bearing_deg']:.0f} deg "
                "from the target",
                fontsize=10,
                y=_TITLE_Y,
            )
    ax.set_xlabel("east, m")
    ax.set_ylabel("north, m")
    ax.set_aspect("equal", adjustable="datalim")
    grid(ax)
    return _finish(fig, [ax], "Plan view of the descent", Path(path))


def warm_figures() -> None:
    """Pay a process's first-figure costs ahead: import Matplotlib, build every layout of the
    process's figure pool and draw a synthetic two-method drop on each (axes, tick objects,
    the canvas's renderer, fonts, the glyphs of digits and of the labels), and compile the GPS
    fixes' geometry for the first `FIX_BUCKET`. The first drop the process writes then draws
    as the next ones do (the figures are the same: each is drawn on an emptied pooled figure).

    Meant to run while the drop is computed: in a thread of the command (the pool's lock is
    held while drawing, so a `write_figures` that starts meanwhile waits for it) or in an
    output worker as it starts. Nothing is left on disk."""
    import tempfile

    best, other, errors, events = _synthetic_drop()
    o = (0.6, -1.2, 100.0)
    _fixes_ned(np.full(1, o[0]), np.full(1, o[1]), np.full(1, o[2]), o)
    with tempfile.TemporaryDirectory(prefix="pdpas-warm-") as tmp:
        write_figures(tmp, {"paper": other, "best": best}, None, events, errors)
        descent_plan_figure(Path(tmp) / "plan.png", best, events, None, None, (34.0, -117.0, 0.0))


def warm_jobs(out_dir: str | Path) -> list[tuple[str, tuple, float]]:
    """`figure_jobs` of a synthetic one-method drop (no JAX: no GPS fixes), into ``out_dir``,
    one per layout of the pool, the largest first: what a figure worker draws while it waits
    for its first drop (`_figure_workers`)."""
    best, _, errors, events = _synthetic_drop()
    jobs = figure_jobs(out_dir, {"best": best}, None, events, {"best": errors["best"]})
    first: dict[str, tuple] = {}
    for job in jobs:  # the layouts: velocity and error figures share one (4 panels)
        first.setdefault("velocity" if job[0] == "error" else job[0], job)
    return sorted(first.values(), key=lambda job: -job[2])


def _synthetic_drop():
    """A synthetic 62 s two-method drop: (best, other, errors, events) for the warm-ups."""
    n = 1000
    t = np.linspace(-2.0, 60.0, n)
    ramp = np.linspace(0.0, 1.0, n)
    cols = {
        "t": t,
        "n": 400.0 * ramp,
        "e": -150.0 * ramp**2,
        "d": -1000.0 + 950.0 * ramp,
        "vn": np.sin(t),
        "ve": np.cos(t),
        "vd": 20.0 - 15.0 * ramp,
        "roll_deg": 10.0 * np.sin(t),
        "pitch_deg": 5.0 * np.cos(t),
        "yaw_deg": (200.0 * ramp) % 360.0 - 180.0,
    }
    cols.update({s: 0.5 + ramp for s in SIGMA_COLUMNS.values()})
    best = pd.DataFrame(cols)
    other = best.assign(vn=best["vn"] + 0.1, yaw_deg=best["yaw_deg"] - 1.0)
    series = pd.DataFrame({"t": t, **{q: 0.2 * np.sin(t + k) for k, q in enumerate(QUANTITIES)}})
    errors = {"paper": {"series": series}, "best": {"series": series}}
    events = {"first_motion": 0.0, "exit": 5.0, "gps_acquired": 20.0, "impact": 58.0}
    return best, other, errors, events
