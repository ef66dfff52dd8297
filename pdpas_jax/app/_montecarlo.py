"""Monte Carlo accuracy of the processing: many simulated drops of one scenario and IMU, one batch.

`run_montecarlo` simulates ``n`` drops (seeds ``seed0 .. seed0 + n - 1``,
`pdpas_jax.simulate_drop`), processes them together with
`pdpas_jax.app._campaign.process_campaign` and summarises the errors against the simulator's truth
two ways:

* per phase (`pdpas_jax.app._campaign_report.ERROR_PHASES`) and quantity (horizontal and vertical
  position, velocity norm, total attitude angle): the distribution across drops of each drop's
  RMS error over the phase: the RMS over drops, mean, sample std, p50, p95 and max;
* over time: each drop's error series (`pdpas_jax.app._analysis.error_analysis`) is binned on a
  common grid of time since the drop's *true* exit (`BIN_S` bins; the true exit is a fixed
  physical origin, free of the detector's error), each drop giving its RMS per bin; across drops
  per bin: RMS, p50 and p95, and the mean 1-sigma the solution reports for the same quantity
  (horizontal ``hypot(sigma_n, sigma_e)``, vertical ``sigma_d``, attitude the root sum square of
  the Euler sigmas). This shows where the error lives: in the aircraft, at exit, through the GPS
  outage, at reacquisition, in the descent and at impact; the mean detected events are marked.

`write_montecarlo` writes ``montecarlo.json``, ``montecarlo_drops.csv`` (the per-drop table of
`pdpas_jax.app._campaign_report.campaign_table` with the seed) and ``montecarlo.png``, atomically.
`montecarlo_command` is the body of ``pdpas montecarlo``.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from pyproj import Geod

from .._data.io import _json_writer, _table_writer
from ._analysis import QUANTITIES
from ._campaign import CampaignResult, process_campaign
from ._campaign_report import (
    ERROR_PHASES,
    TABLE_QUANTITIES,
    campaign_impact_statistics,
    campaign_table,
    error_column,
    impact_figure,
)
from ._coords import Target
from ._impact import impact_point, impact_statistics
from ._paths import OutputSet
from ._plotting import DPI
from ._plotting import EVENT_STYLES as _EVENTS

__all__ = [
    "BIN_S",
    "GROWTH_QUANTITIES",
    "MonteCarloError",
    "MonteCarloResult",
    "run_montecarlo",
    "phase_statistics",
    "error_growth",
    "impact_comparison",
    "montecarlo_figure",
    "write_montecarlo",
    "montecarlo_command",
]

_GEOD = Geod(ellps="WGS84")
BIN_S = 0.5  # s: width of the time-since-exit bins
#: Quantities of the error-growth grid -> the sigma columns whose root sum square is its sigma.
GROWTH_QUANTITIES: dict[str, tuple[str, ...]] = {
    "pos_horiz_m": ("sigma_n", "sigma_e"),
    "pos_vert_m": ("sigma_d",),
    "att_deg": ("sigma_roll_deg", "sigma_pitch_deg", "sigma_yaw_deg"),
}
_MARKED_EVENTS = ("exit", "opening_shock", "gps_acquired", "impact")  # Events fields


class MonteCarloError(ValueError):
    """A Monte Carlo run asked for something impossible (n < 1, unknown scenario or preset)."""


@dataclass
class MonteCarloResult:
    """A Monte Carlo run: its drops' table, their error statistics and the processing results.

    Attributes:
        scenario, preset, duration, jamming: the simulation settings.
        seeds: the seeds, in drop order.
        campaign: the processing results (`CampaignResult`).
        table: `campaign_table` with ``seed``, ``true_exit_s`` (after first motion) and
            ``true_gps_outage_s`` (true exit to true reacquisition) added after ``name``.
        phase_stats: ``{phase: {quantity: {"n", "rms", "mean", "std", "p50", "p95", "max"}}}``,
            statistics across drops of the per-drop RMS (`phase_statistics`).
        growth: per time-since-exit bin (`error_growth`).
        per_drop_growth: ``{quantity: (n_drops, n_bins)}`` per-drop RMS per bin (NaN: no sample).
        events: mean detected ``exit``, ``opening_shock``, ``gps_acquired``, ``impact`` in s
            since the true exit (NaN where never detected), and ``n_<event>`` drops detected.
        timings: seconds: ``simulate``, ``process``, ``statistics``.
        impact: `impact_comparison`: the campaign's impact statistics from the solutions next
            to the same from the simulator's true impact points (None: no drop has both).
    """

    scenario: str
    preset: str
    duration: str
    jamming: bool
    seeds: list[int]
    campaign: CampaignResult
    table: pd.DataFrame
    phase_stats: dict[str, dict[str, dict[str, Any]]]
    growth: pd.DataFrame
    per_drop_growth: dict[str, np.ndarray]
    events: dict[str, float]
    timings: dict[str, float] = field(default_factory=dict)
    impact: dict[str, Any] | None = None


def _validate(scenario: str, preset: str, n: int, duration: str) -> None:
    from .._sim import IMU_PRESETS, PROFILES

    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
        raise MonteCarloError(f"the number of drops must be an integer >= 1, got {n!r}")
    if scenario not in PROFILES:
        raise MonteCarloError(f"unknown scenario {scenario!r}: expected one of {sorted(PROFILES)}")
    if preset not in IMU_PRESETS:
        raise MonteCarloError(
            f"unknown IMU preset {preset!r}: expected one of {sorted(IMU_PRESETS)}"
        )
    if duration not in ("short", "full"):
        raise MonteCarloError(f"duration must be 'short' or 'full', got {duration!r}")


def _spread(x: np.ndarray) -> dict[str, Any]:
    x = np.asarray(x, np.float64)
    x = x[np.isfinite(x)]
    n = int(x.size)
    if n == 0:
        return {k: None for k in ("rms", "mean", "std", "p50", "p95", "max")} | {"n": 0}
    return {
        "n": n,
        "rms": float(np.sqrt(np.mean(x * x))),
        "mean": float(np.mean(x)),
        "std": float(np.std(x, ddof=1)) if n > 1 else None,
        "p50": float(np.percentile(x, 50.0)),
        "p95": float(np.percentile(x, 95.0)),
        "max": float(np.max(x)),
    }


def phase_statistics(table: pd.DataFrame) -> dict[str, dict[str, dict[str, Any]]]:
    """Across the drops processed, per phase and quantity, the spread of the per-drop RMS error.

    Args:
        table: from `campaign_table`.

    Returns:
        ``{phase: {quantity: {"n", "rms", "mean", "std", "p50", "p95", "max"}}}`` over the
        per-drop values of ``{phase}_{quantity}_rms``: ``rms`` is ``sqrt(mean(v**2))`` (the RMS
        error of the pooled drops when each has the same number of samples), ``std`` the sample
        standard deviation (None for one drop); all None (``n`` 0) where no drop has a value.
    """
    ok = table[table["status"] == "ok"]
    return {
        p: {
            q: _spread(ok[error_column(p, q, "rms")].to_numpy(np.float64)) for q in TABLE_QUANTITIES
        }
        for p in ERROR_PHASES
    }


def _rss(series: pd.DataFrame, columns: tuple[str, ...]) -> np.ndarray | None:
    if not all(c in series.columns for c in columns):
        return None
    s = np.stack([series[c].to_numpy(np.float64) for c in columns], -1)
    return np.sqrt(np.sum(s * s, axis=-1))


def error_growth(
    series: list[pd.DataFrame], t_zero: list[float], bin_s: float = BIN_S
) -> tuple[pd.DataFrame, dict[str, np.ndarray]]:
    """Error as a function of time since exit, across drops.

    Args:
        series: per drop, the ``series`` of `pdpas_jax.app._analysis.error_analysis` (``t`` s on the
            drop's relative clock, the error columns, optionally ``sigma_*``).
        t_zero: per drop, the time (same clock) that becomes zero: the exit.
        bin_s: bin width, s; bins are ``[k bin_s, (k + 1) bin_s)``.

    Returns:
        ``(growth, per_drop)``: ``growth`` has one row per bin from the earliest to the latest
        sample of any drop: ``t_since_exit_s`` (bin centre), ``n_drops`` (drops with a sample in
        the bin) and, per quantity ``q`` of `GROWTH_QUANTITIES` present, ``q_rms`` (the RMS over
        drops of the per-drop bin RMS), ``q_p50``, ``q_p95`` (percentiles of the per-drop bin RMS)
        and ``q_sigma`` (the mean over drops of the mean reported 1-sigma in the bin; NaN without
        sigma columns). ``per_drop``: ``{q: (n_drops, n_bins)}`` per-drop bin RMS, NaN where a
        drop has no sample.
    """
    if len(series) != len(t_zero):
        raise ValueError("series and t_zero need one entry per drop")
    rel = [s["t"].to_numpy(np.float64) - z for s, z in zip(series, t_zero, strict=True)]
    finite = [r[np.isfinite(r)] for r in rel]
    if not any(r.size for r in finite):
        return pd.DataFrame({"t_since_exit_s": [], "n_drops": []}), {}
    k_lo = int(math.floor(min(r.min() for r in finite if r.size) / bin_s))
    k_hi = int(math.floor(max(r.max() for r in finite if r.size) / bin_s))
    n_bins = k_hi - k_lo + 1
    centres = (np.arange(k_lo, k_hi + 1) + 0.5) * bin_s
    out: dict[str, np.ndarray] = {"t_since_exit_s": centres}
    per_drop: dict[str, np.ndarray] = {}
    sigma_drop: dict[str, np.ndarray] = {}
    any_sample = np.zeros((len(series), n_bins), bool)
    for q, sig_cols in GROWTH_QUANTITIES.items():
        if not any(q in s.columns for s in series):
            continue
        rms = np.full((len(series), n_bins), np.nan)
        sig = np.full((len(series), n_bins), np.nan)
        for i, (s, r) in enumerate(zip(series, rel, strict=True)):
            if q not in s.columns:
                continue
            e = s[q].to_numpy(np.float64)
            ok = np.isfinite(e) & np.isfinite(r)
            k = np.floor(r[ok] / bin_s).astype(np.int64) - k_lo
            cnt = np.bincount(k, minlength=n_bins)
            ss = np.bincount(k, weights=e[ok] ** 2, minlength=n_bins)
            have = cnt > 0
            rms[i, have] = np.sqrt(ss[have] / cnt[have])
            any_sample[i] |= have
            sg = _rss(s, sig_cols)
            if sg is not None:
                oks = ok & np.isfinite(sg)
                ks = np.floor(r[oks] / bin_s).astype(np.int64) - k_lo
                cs = np.bincount(ks, minlength=n_bins)
                su = np.bincount(ks, weights=sg[oks], minlength=n_bins)
                sig[i, cs > 0] = su[cs > 0] / cs[cs > 0]
        per_drop[q] = rms
        sigma_drop[q] = sig
    out["n_drops"] = any_sample.sum(axis=0)
    for q, rms in per_drop.items():
        n_q = np.isfinite(rms).sum(axis=0)
        have = n_q > 0
        col = {s: np.full(n_bins, np.nan) for s in ("rms", "p50", "p95", "sigma")}
        if have.any():
            r = rms[:, have]
            col["rms"][have] = np.sqrt(np.nanmean(r * r, axis=0))
            col["p50"][have] = np.nanpercentile(r, 50.0, axis=0)
            col["p95"][have] = np.nanpercentile(r, 95.0, axis=0)
        sg = sigma_drop[q]
        has_sig = np.isfinite(sg).any(axis=0)
        if has_sig.any():
            col["sigma"][has_sig] = np.nanmean(sg[:, has_sig], axis=0)
        for s, v in col.items():
            out[f"{q}_{s}"] = v
    return pd.DataFrame(out), per_drop


def impact_comparison(table: pd.DataFrame, sims: dict[str, Any]) -> dict[str, Any] | None:
    """The campaign's impact statistics from the solutions against the simulator's truth.

    The estimated statistics are `campaign_impact_statistics` of the table (scored about the
    common target, else about the mean point of impact); the true ones are `impact_statistics`
    of the true impact points (the truth trajectory at the simulator's ``t_impact``, through the
    same `impact_point`) of the same drops about the same centre: the target, else the true
    points' own mean point of impact, so that both CEPs measure the same thing.

    Args:
        table: from `campaign_table`.
        sims: drop name -> its `pdpas_jax.SimulatedDrop`.

    Returns:
        ``{"estimated": {...}, "truth": {...}, "cep_rel_error", "r95_rel_error",
        "mpi_offset_m"}`` (the horizontal distance between the two mean points of impact), or
        None when no drop has an estimated impact point.
    """
    est = campaign_impact_statistics(table)
    if est is None:
        return None
    tgt = est.get("target")
    target = (
        None
        if tgt is None
        else Target(tgt["lat_deg"], tgt["lon_deg"], None, tuple(tgt["radius_m"] or ()))
    )
    lat, lon = [], []
    for name in est["drops"]:
        sim = sims[name]
        p = impact_point(sim.drop.truth, float(sim.truth["t_impact"]))
        lat.append(p["lat_deg"])
        lon.append(p["lon_deg"])
    true = impact_statistics(lat, lon, target)
    m_est, m_true = est["mean_point_of_impact"], true["mean_point_of_impact"]
    _, _, d = _GEOD.inv(m_est["lon_deg"], m_est["lat_deg"], m_true["lon_deg"], m_true["lat_deg"])
    keep = ("n_drops", "cep_m", "r95_m", "cep_centre", "mean_point_of_impact",
            "dispersion_ellipse")  # fmt: skip
    return {
        "estimated": est,
        "truth": {k: true[k] for k in keep},
        "cep_rel_error": abs(est["cep_m"] / true["cep_m"] - 1.0) if true["cep_m"] else math.nan,
        "r95_rel_error": abs(est["r95_m"] / true["r95_m"] - 1.0) if true["r95_m"] else math.nan,
        "mpi_offset_m": float(d),
    }


def run_montecarlo(
    scenario: str,
    preset: str,
    n: int,
    *,
    seed0: int = 0,
    duration: str = "short",
    jamming: bool = False,
    progress: Callable[[str], None] | None = print,
    **campaign_kwargs: Any,
) -> MonteCarloResult:
    """Simulate ``n`` drops, process them as one campaign and summarise their errors.

    Args:
        scenario: a simulator scenario (``"cds"``, ``"personnel"``, ``"guided"``).
        preset: an IMU preset name (`pdpas_jax.IMU_PRESETS`).
        n: number of drops (>= 1); seeds ``seed0 .. seed0 + n - 1``.
        seed0: the first seed.
        duration: ``"short"`` (under 2 min recorded) or ``"full"`` (about 15 min).
        jamming: add one random GPS outage of 10-30 s under canopy to each drop.
        progress: called with one line per step (None: silent); also passed to the campaign.
        **campaign_kwargs: passed to `process_campaign`.

    Returns:
        A `MonteCarloResult`.

    Raises:
        MonteCarloError: n < 1, an unknown scenario, preset or duration.
    """
    from .._sim import simulate_drop

    _validate(scenario, preset, n, duration)
    say = progress or (lambda _s: None)
    seeds = [int(seed0) + i for i in range(int(n))]
    t0 = time.perf_counter()
    sims = []
    from ._progress import Progress

    bar = Progress(len(seeds), "drops simulated", enabled=None if progress else False)
    for seed in seeds:
        sim = simulate_drop(
            scenario, preset, seed=seed, duration=duration, jamming="random" if jamming else None
        )
        sims.append(sim)
        bar()
    t_sim = time.perf_counter() - t0
    say(f"  simulated {n} drop(s) in {t_sim:.1f} s")
    say(f"  processing {n} drop(s) as one campaign")
    t1 = time.perf_counter()
    campaign = process_campaign([s.drop for s in sims], progress=progress, **campaign_kwargs)
    t_proc = time.perf_counter() - t1
    say(
        f"  processed {len(campaign.results)} drop(s), {len(campaign.failures)} failed "
        f"({t_proc:.1f} s)"
    )

    t1 = time.perf_counter()
    table = campaign_table(campaign)
    by_name = {s.drop.settings.name: (seed, s) for seed, s in zip(seeds, sims, strict=True)}
    info = {"seed": [], "true_exit_s": [], "true_gps_outage_s": []}
    for name in table["name"]:
        seed, sim = by_name.get(name, (None, None))
        tr = sim.truth if sim is not None else {}
        fm = sim.drop.settings.first_motion if sim is not None else math.nan
        info["seed"].append(seed)
        info["true_exit_s"].append(float(tr.get("t_exit", math.nan)) - fm)
        info["true_gps_outage_s"].append(
            float(tr.get("t_gps_reacquired", math.nan)) - float(tr.get("t_exit", math.nan))
        )
    for j, (k, v) in enumerate(info.items()):
        table.insert(1 + j, k, pd.array(v, dtype="Int64") if k == "seed" else v)

    series, zeros, detected = [], [], {k: [] for k in _MARKED_EVENTS}
    for name, res in campaign.results.items():
        sim = by_name[name][1]
        by_ref = (res.errors or {}).get("best") or next(iter((res.errors or {}).values()), {})
        analysis = by_ref.get("truth") or by_ref.get("ktm")
        if analysis is None or not isinstance(analysis.get("series"), pd.DataFrame):
            continue
        t_exit = float(sim.truth["t_exit"])
        series.append(analysis["series"])
        zeros.append(t_exit)
        for k in _MARKED_EVENTS:
            v = getattr(res.events, k)
            detected[k].append(math.nan if v is None else float(v) - t_exit)
    growth, per_drop = error_growth(series, zeros)
    events: dict[str, float] = {}
    for k, v in detected.items():
        v = np.asarray(v, np.float64)
        events[k] = float(np.nanmean(v)) if np.isfinite(v).any() else math.nan
        events[f"n_{k}"] = int(np.isfinite(v).sum())
    impact = impact_comparison(table, {n: s for n, (_, s) in by_name.items()})
    timings = {
        "simulate": t_sim,
        "process": t_proc,
        "statistics": time.perf_counter() - t1,
    }
    return MonteCarloResult(
        scenario=scenario,
        preset=preset,
        duration=duration,
        jamming=bool(jamming),
        seeds=seeds,
        campaign=campaign,
        table=table,
        phase_stats=phase_statistics(table),
        growth=growth,
        per_drop_growth=per_drop,
        events=events,
        timings=timings,
        impact=impact,
    )


# --------------------------------------------------------------------------------------------
# figure and files


def _mark_events(ax, events: dict[str, float], label: bool) -> None:
    for k in _MARKED_EVENTS:
        v = events.get(k)
        if v is None or not math.isfinite(v):
            continue
        name, colour, style = _EVENTS.get(k, ("opening", "tab:orange", ":"))
        ax.axvline(v, color=colour, ls=style, lw=1.0, label=f"mean {name}" if label else None)


def montecarlo_figure(mc: MonteCarloResult, path: str | os.PathLike) -> Path:
    """``montecarlo.png``: error against time since exit (per-drop bin RMS in grey, the p50 line
    and the p50..p95 band across drops, the RMS over drops and the mean reported sigma) for
    horizontal and vertical position and attitude, the mean detected events marked; beside each,
    the per-drop RMS per phase as boxes and dots."""
    g = mc.growth
    fig = Figure(figsize=(13.0, 10.0), dpi=DPI)
    axes = fig.subplots(3, 2, gridspec_kw={"width_ratios": [2.4, 1.0]})
    rng = np.random.default_rng(0)
    phases = [p for p in ERROR_PHASES if p != "all"]
    ok = mc.table[mc.table["status"] == "ok"]
    for row, q in enumerate(GROWTH_QUANTITIES):
        ax, bx = axes[row]
        label, unit = QUANTITIES[q]
        if f"{q}_rms" in g.columns and len(g):
            t = g["t_since_exit_s"].to_numpy()
            for k, per in enumerate(mc.per_drop_growth.get(q, [])):
                ax.plot(t, per, color="0.7", lw=0.6, label="drops" if k == 0 else None)
            ax.fill_between(
                t,
                g[f"{q}_p50"],
                g[f"{q}_p95"],
                color="tab:red",
                alpha=0.25,
                lw=0,
                label="p50..p95 across drops",
            )
            ax.plot(t, g[f"{q}_p50"], color="tab:red", lw=1.4, label="p50")
            ax.plot(t, g[f"{q}_rms"], color="k", lw=1.0, ls="--", label="RMS over drops")
            if np.isfinite(g[f"{q}_sigma"]).any():
                ax.plot(
                    t, g[f"{q}_sigma"], color="tab:blue", lw=1.2, ls=":", label="mean reported 1σ"
                )
        _mark_events(ax, mc.events, label=row == 0)
        ax.set_ylabel(f"{label} error ({unit})")
        ax.grid(True, alpha=0.3)
        if row == 0:
            ax.legend(fontsize=7, ncol=3, loc="upper right")
        if row == 2:
            ax.set_xlabel(f"time since true exit (s), {BIN_S:g} s bins")
        vals = [ok[error_column(p, q, "rms")].dropna().to_numpy(np.float64) for p in phases]
        pos = [i for i, v in enumerate(vals) if v.size]
        if pos:
            bx.boxplot([vals[i] for i in pos], positions=pos, widths=0.5, showfliers=False)
        for i, v in enumerate(vals):
            bx.scatter(
                i + rng.uniform(-0.15, 0.15, v.size), v, s=10, color="tab:red", alpha=0.6, zorder=3
            )
        bx.set_xticks(range(len(phases)), [p.replace("_", "\n") for p in phases], fontsize=8)
        bx.set_xlim(-0.6, len(phases) - 0.4)
        bx.set_ylabel(f"per-drop RMS ({unit})")
        bx.grid(True, axis="y", alpha=0.3)
    jam = ", GPS jamming" if mc.jamming else ""
    fig.suptitle(
        f"Monte Carlo: {mc.scenario} drops, {mc.preset} IMU, {len(ok)} of {len(mc.table)} "
        f"processed ({mc.duration}{jam})"
    )
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    return path


def _summary(mc: MonteCarloResult) -> dict[str, Any]:
    g = mc.growth
    return {
        "scenario": mc.scenario,
        "imu": mc.preset,
        "duration": mc.duration,
        "jamming": mc.jamming,
        "seeds": mc.seeds,
        "n": len(mc.seeds),
        "n_processed": len(mc.campaign.results),
        "failures": dict(mc.campaign.failures),
        "reference": sorted({r for r in mc.table["reference"] if r}),
        "phase_stats": mc.phase_stats,
        "events_since_true_exit_s": mc.events,
        "growth": {
            "bin_s": BIN_S,
            "time": "s since the true exit; per bin across drops of the per-drop RMS",
            "columns": {c: g[c].tolist() for c in g.columns},
        },
        "timings_s": {**mc.timings, **{f"campaign_{k}": v for k, v in mc.campaign.timings.items()}},
        "impact": mc.impact,
    }


def write_montecarlo(out_dir: str | os.PathLike, mc: MonteCarloResult) -> Path:
    """Write ``montecarlo.json`` (settings, per-phase statistics, the error-growth grid, mean
    events, timings, the impact statistics against truth; NaN as null),
    ``montecarlo_drops.csv`` (`MonteCarloResult.table`), ``montecarlo.png``
    (`montecarlo_figure`) and, where drops have impact points, ``montecarlo_impact.png``
    (`impact_figure` of the estimated points) into ``out_dir``, all or nothing: the files are
    built in a staging folder inside ``out_dir`` and moved into place together under the
    folder's lock (`pdpas_jax.app._paths.OutputSet`), so an interrupted run leaves the earlier
    files and two runs on one folder end with one run's three files. Returns ``out_dir``."""
    out = Path(out_dir)
    with OutputSet(out, "montecarlo") as outs:
        montecarlo_figure(mc, outs.path("montecarlo.png"))
        _json_writer(_summary(mc))(outs.path("montecarlo.json"))
        _table_writer(mc.table)(outs.path("montecarlo_drops.csv"))
        if mc.impact is not None:
            impact_figure(mc.impact["estimated"], outs.path("montecarlo_impact.png"))
        outs.publish()
    return out


def _cell(x: Any, width: int = 9) -> str:
    return f"{x:{width}.3f}" if isinstance(x, float) and math.isfinite(x) else f"{'-':>{width}s}"


def print_phase_table(mc: MonteCarloResult, print_fn: Callable[[str], None] = print) -> None:
    """The per-phase statistics as a text table."""
    stats = ("rms", "mean", "std", "p50", "p95", "max")
    print_fn(f"\n{'phase':12s} {'quantity':13s} {'n':>3s} " + " ".join(f"{s:>9s}" for s in stats))
    for p, by_q in mc.phase_stats.items():
        for q, st in by_q.items():
            if not st["n"]:
                continue
            cells = " ".join(_cell(st[s]) for s in stats)
            print_fn(f"{p:12s} {q:13s} {st['n']:3d} {cells}")


def montecarlo_command(args: argparse.Namespace) -> int:
    """``pdpas montecarlo --scenario S --imu PRESET --n N --out OUT [--seed0 K]
    [--duration short|full] [--jamming]``: simulate, process, print the per-phase table and
    write `write_montecarlo`'s files. Raises `MonteCarloError` for a bad request."""
    seed0 = int(getattr(args, "seed0", 0) or 0)
    duration = getattr(args, "duration", None) or "short"
    jamming = bool(getattr(args, "jamming", False))
    _validate(args.scenario, args.imu, args.n, duration)
    t0 = time.perf_counter()
    print(
        f"pdpas montecarlo: {args.n} {args.scenario} drop(s), IMU {args.imu}, seeds "
        f"{seed0}..{seed0 + args.n - 1}, {duration}{', jamming' if jamming else ''}"
    )
    mc = run_montecarlo(
        args.scenario, args.imu, args.n, seed0=seed0, duration=duration, jamming=jamming
    )
    out = write_montecarlo(args.out, mc)
    print_phase_table(mc)
    for name, reason in mc.campaign.failures.items():
        print(f"failed: {name}: {reason}")
    if mc.impact is not None:
        e, t = mc.impact["estimated"], mc.impact["truth"]
        print(
            f"\nimpact: CEP {e['cep_m']:.2f} m (truth {t['cep_m']:.2f} m), R95 {e['r95_m']:.2f} m "
            f"(truth {t['r95_m']:.2f} m), about the {e['cep_centre'].replace('_', ' ')}"
        )
    print(f"\ndone in {time.perf_counter() - t0:.1f} s")
    files = ["montecarlo.json", "montecarlo_drops.csv", "montecarlo.png"]
    for f in files + (["montecarlo_impact.png"] if mc.impact is not None else []):
        print(f"  {out / f}")
    return 0
