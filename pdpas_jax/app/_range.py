"""What a test range reports about a drop, wired into the run: performance, impact, maps.

Two entry points, one for each end of `pdpas_jax.app._pipeline`:

* `range_summary` (from ``finish_drop``): ``summary.json["performance"]``
  (`pdpas_jax.app._performance.parachute_performance`) and ``summary.json["impact"]``
  (`pdpas_jax.app._impact.impact_point`, with the miss distance and bearing where the drop has
  a ``[target]``), both from the primary method's trajectory (``best`` when it was run, else
  the first method). A ``kind = "flight"`` record has neither: it has no exit, opening or
  landing to measure.
* `write_range_outputs` (from ``write_outputs``): the trajectory with ``easting_m`` /
  ``northing_m`` columns in the ``--crs`` projected CRS (default: the UTM zone of the drop's
  ``[origin]``), the impact point's easting/northing in the summary, ``OUT/track.kml`` (KML 2.2:
  the track, the events, the impact point, the target and its rings) and the plan-view figure
  of the descent (``descent_plan.png``) that the report shows in its "Impact" section.

`check_target` resolves ``[target]`` before any processing, so that a bad one fails at once
with a `DropError` naming the ``target.*`` key.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pandas as pd
from pyproj import CRS

from .._data.drop import Drop
from ._coords import (
    Target,
    add_projected_columns,
    crs_label,
    parse_crs,
    resolve_target,
    to_projected,
    utm_crs,
)
from ._figures import descent_plan_figure
from ._impact import impact_point
from ._kml import write_kml
from ._performance import parachute_performance

__all__ = [
    "NOT_EVENT_TIMES",
    "primary_method",
    "check_target",
    "check_crs_option",
    "range_summary",
    "projection",
    "RangeOutputs",
    "write_range_outputs",
]

#: ``Events`` fields that are values, not times (never an event row or placemark).
NOT_EVENT_TIMES = ("opening_peak_g",)


def primary_method(frames: dict) -> str:
    """The method the range numbers come from: ``best`` when it was run, else the first."""
    if not frames:
        raise ValueError("no solution to report")
    return "best" if "best" in frames else next(iter(frames))


def check_target(drop: Drop) -> Target | None:
    """The drop's resolved ``[target]`` (WGS84), or None without one.

    Raises:
        DropError: a bad ``[target]`` (`pdpas_jax.app._coords.resolve_target`), naming
            ``drop.toml`` and the key.
    """
    tgt = drop.settings.target
    return None if tgt is None else resolve_target(tgt)


def _relative(df: pd.DataFrame, epoch: float) -> pd.DataFrame:
    out = df.copy()
    out["t"] = out["t"].to_numpy(dtype=np.float64) - epoch
    return out


def range_summary(drop: Drop, frames: dict[str, pd.DataFrame], events, imu) -> dict[str, Any]:
    """``{"performance", "impact"}`` of a drop's summary (empty for ``kind = "flight"``).

    Args:
        drop: the drop (its settings: kind, stated ``[time] exit`` / ``impact``, ``[target]``).
        frames: method -> contract trajectory table on the drop's absolute clock (``t + epoch``,
            as `pdpas_jax.app._pipeline.trajectory_frame` makes them).
        events: the detected `Events` (relative times).
        imu: the processed IMU record (`Imu` increments) or the `Drop`, for the opening shock.

    Returns:
        ``{"performance": dict, "impact": dict | None}`` with times on the absolute clock;
        ``impact`` is None when the impact time is unknown or outside the solution.
    """
    s = drop.settings
    if s.kind != "drop" or not frames:
        return {}
    traj = _relative(frames[primary_method(frames)], drop.epoch)
    target = check_target(drop)
    impact_t = s.impact if s.impact is not None else events.impact
    performance = parachute_performance(
        traj, imu, events, exit_t=s.exit, impact_t=impact_t, epoch=drop.epoch
    )
    impact = (
        impact_point(traj, impact_t, target, epoch=drop.epoch) if impact_t is not None else None
    )
    return {"performance": performance, "impact": impact}


def projection(drop: Drop, crs: str | int | CRS | None = None) -> CRS:
    """The projected CRS of the maps: ``crs`` (``--crs``) or the UTM zone of ``[origin]``.

    Raises:
        DropError: an unknown or geographic ``crs`` (naming ``--crs``).
    """
    if crs is None:
        o = drop.settings.origin
        return utm_crs(o.lat_deg, o.lon_deg)
    return crs if isinstance(crs, CRS) else parse_crs(crs)


class RangeOutputs(NamedTuple):
    """What `write_range_outputs` gives back to ``write_outputs``."""

    frame: pd.DataFrame  # the primary trajectory (absolute clock) with easting_m, northing_m
    summary: dict  # the summary with the impact's easting/northing and the CRS
    figures: list[Path]  # the range's figures (descent_plan.png), for the report
    kml: Path | None  # OUT/track.kml


def write_range_outputs(
    out_dir: str | Path,
    result,
    primary: str,
    summary: dict,
    crs: str | int | CRS | None = None,
    *,
    plan_figure: bool = True,
) -> RangeOutputs:
    """Projected coordinates, ``track.kml`` and the plan-view figure of one run.

    Args:
        out_dir: the output folder (exists).
        result: the `ProcessResult` (``drop``, ``events``, ``frames``).
        primary: the method written as ``trajectory.csv``.
        summary: the summary about to be written; a copy is returned with
            ``summary["impact"]["easting_m"/"northing_m"/"crs"]`` and ``summary["crs"]``.
        crs: ``--crs`` (``"EPSG:NNNN"``), or None for the UTM zone of the origin.
        plan_figure: draw the plan view (False: ``campaign --outputs minimal``).

    Returns:
        `RangeOutputs`.
    """

    out_dir = Path(out_dir)
    drop = result.drop
    proj = projection(drop, crs)
    label = crs_label(proj)
    frame = add_projected_columns(result.frames[primary], proj)
    summary = dict(summary)
    summary["crs"] = label
    impact = summary.get("impact")
    if impact is not None:
        e, n = to_projected(impact["lat_deg"], impact["lon_deg"], proj)
        summary["impact"] = {**impact, "easting_m": float(e), "northing_m": float(n), "crs": label}
        impact = summary["impact"]
    target = check_target(drop)
    rel = _relative(result.frames[primary], drop.epoch)
    events = {k: v for k, v in result.events.as_dict().items() if k not in NOT_EVENT_TIMES}
    if impact is not None:  # the stated [time] impact where given, as the summary has it
        events["impact"] = float(impact["t"]) - drop.epoch
    name = summary.get("drop") or drop.settings.name or out_dir.name
    kml = write_kml(
        out_dir / "track.kml",
        rel,
        name=str(name),
        events=events,
        impact=impact,
        target=target,
    )
    figures: list[Path] = []
    if plan_figure and drop.settings.kind == "drop":
        o = drop.settings.origin
        fig = descent_plan_figure(
            out_dir / "descent_plan.png", rel, events, impact, target, (o.lat_deg, o.lon_deg, o.h_m)
        )
        if fig is not None:
            figures.append(fig)
    return RangeOutputs(frame, summary, figures, kml)


def check_crs_option(crs: str | None) -> None:
    """Fail early on a bad ``--crs``, before any drop is processed.

    Raises:
        DropError: unknown or geographic CRS, naming ``--crs``.
    """
    if crs is not None:
        parse_crs(crs)
