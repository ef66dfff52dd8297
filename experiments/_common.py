"""Shared helpers of the experiment scripts: timing, target rows and the JSON/table output."""

import json
import platform
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import jax

RESULTS = Path(__file__).resolve().parent / "results"


def _shared_data() -> Path:
    """``../shared/data`` beside the checkout (a git worktree sits deeper: the first parent
    that holds it)."""
    for p in Path(__file__).resolve().parents:
        if (p / "shared" / "data").is_dir():
            return p / "shared" / "data"
    return Path(__file__).resolve().parents[2] / "shared" / "data"


#: the workplace's shared data (never copied into the repo)
SHARED = _shared_data()


def median_time(fn: Callable[[], object], repeats: int = 5) -> float:
    """Median wall time of ``fn()`` in seconds, after one untimed warm-up call."""
    jax.block_until_ready(fn())
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def first_call_time(fn: Callable[[], object]) -> float:
    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    return time.perf_counter() - t0


def target(name: str, value: float, goal: float, unit: str, smaller_is_better: bool) -> dict:
    met = value <= goal if smaller_is_better else value >= goal
    op = "<=" if smaller_is_better else ">="
    return {
        "name": name,
        "value": value,
        "target": f"{op} {goal:g}",
        "unit": unit,
        "met": bool(met),
    }


def target_range(name: str, value: float, low: float, high: float, unit: str) -> dict:
    """A target met when ``low <= value <= high`` (a coverage, a ratio that must be honest)."""
    return {
        "name": name,
        "value": value,
        "target": f"{low:g}..{high:g}",
        "unit": unit,
        "met": bool(low <= value <= high),
    }


def print_table(rows: list[dict], columns: list[str]) -> None:
    widths = [max(len(c), *(len(_fmt(r.get(c))) for r in rows)) for c in columns]
    print("  ".join(c.ljust(w) for c, w in zip(columns, widths, strict=True)))
    for r in rows:
        print("  ".join(_fmt(r.get(c)).ljust(w) for c, w in zip(columns, widths, strict=True)))


def _fmt(x) -> str:
    if isinstance(x, float):
        return f"{x:.4g}"
    return "" if x is None else str(x)


def write_results(script: str, targets: list[dict], **extra) -> Path:
    """Write ``experiments/results/<script>.json`` and print the targets as a table."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    out = RESULTS / f"{Path(script).stem}.json"
    payload = {
        "script": Path(script).name,
        "machine": {
            "platform": platform.platform(),
            "cpus": _cpu_count(),
            "jax": jax.__version__,
            "devices": [str(d) for d in jax.devices()],
        },
        "targets": targets,
        **extra,
    }
    tmp = out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(payload, indent=2, default=float))
    tmp.replace(out)
    print()
    print_table(targets, ["name", "value", "target", "unit", "met"])
    print(f"\nwrote {out}")
    return out


def _cpu_count() -> int:
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
