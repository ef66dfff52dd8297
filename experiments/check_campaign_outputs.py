"""Do two versions of ``pdpas campaign`` write the same outputs? (issue 14: speed work must not
change a number.)

Runs ``pdpas campaign`` of the first N ten-minute benchmark drops (``bench_campaign.py``'s cache,
``experiments/.cache/campaign-10min``) with ``--outputs minimal`` twice, in fresh processes
sharing one compilation cache: once from a reference checkout (``--reference``, e.g. the main
branch's worktree) and once from this one, and compares what they wrote:

* every drop's ``trajectory.parquet``: the same columns, rows and values, to a relative
  difference of at most ``REL_TOL`` (float rounding: a sum taken in another order);
* every drop's ``summary.json``: the same keys and strings, numbers to ``REL_TOL`` (the
  timing entries ``steps`` and the output paths are left out: they differ from run to run);
* ``campaign.csv``: the same rows and columns, numbers to ``REL_TOL``.

Targets: the largest relative difference of each kind <= ``REL_TOL``, and no file or key of one
run missing from the other. The per-drop ``--batch-size`` is ``--batch-size`` (default 4, so
that 8 drops run as two batches and the campaign's pipelining between batches is exercised).

    .venv/bin/python experiments/check_campaign_outputs.py --reference /work/main [--drops 8]

Writes ``experiments/results/check_campaign_outputs.json``.
"""

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from _common import target, write_results  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
CACHE = Path(__file__).resolve().parent / ".cache" / "campaign-10min"
REL_TOL = 1e-9  # relative, against the larger magnitude (or 1 near zero)
SKIP_KEYS = {"steps", "report"}


def run(tree: Path, folders: list[str], out: Path, cache: Path, batch: int) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree), PDPAS_CACHE_DIR=str(cache))
    argv = [sys.executable, "-m", "pdpas_jax.app", "campaign", *folders, "--out", str(out)]
    argv += ["--outputs", "minimal", "--batch-size", str(batch)]
    t0 = time.perf_counter()
    c0 = os.times()
    # run from inside the tree: `python -m` puts the working folder first on sys.path
    proc = subprocess.run(argv, env=env, capture_output=True, text=True, cwd=tree)
    c1 = os.times()
    if proc.returncode != 0:
        raise RuntimeError(f"pdpas campaign from {tree} failed:\n{proc.stdout}\n{proc.stderr}")
    cpu = (c1.children_user - c0.children_user) + (c1.children_system - c0.children_system)
    return {"tree": str(tree), "wall_s": time.perf_counter() - t0, "cpu_s": cpu,
            "log": proc.stdout[-2500:]}  # fmt: skip


def rel_diff(a: np.ndarray, b: np.ndarray) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.shape != b.shape:
        return math.inf
    both_nan = np.isnan(a) & np.isnan(b)
    scale = np.maximum(np.maximum(np.abs(a), np.abs(b)), 1.0)
    d = np.where(both_nan, 0.0, np.abs(a - b) / scale)
    d = np.where(np.isnan(d), math.inf, d)  # NaN in one only
    return float(d.max()) if d.size else 0.0


def compare_json(a, b, path: str, missing: list[str]) -> float:
    """Largest relative difference of the numbers; differing keys/strings go to ``missing``."""
    if isinstance(a, dict) and isinstance(b, dict):
        worst = 0.0
        for k in set(a) | set(b):
            if k in SKIP_KEYS:
                continue
            if k not in a or k not in b:
                missing.append(f"{path}.{k}")
                continue
            worst = max(worst, compare_json(a[k], b[k], f"{path}.{k}", missing))
        return worst
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            missing.append(f"{path} (length {len(a)} vs {len(b)})")
            return 0.0
        return max([compare_json(x, y, f"{path}[{i}]", missing)
                    for i, (x, y) in enumerate(zip(a, b, strict=True))] or [0.0])  # fmt: skip
    num = (int, float)
    if isinstance(a, num) and isinstance(b, num) and not isinstance(a, bool):
        return rel_diff(np.array([a]), np.array([b]))
    if a != b:
        missing.append(f"{path} ({a!r} vs {b!r})")
    return 0.0


def compare_tables(a: pd.DataFrame, b: pd.DataFrame, what: str, missing: list[str]) -> float:
    if list(a.columns) != list(b.columns) or len(a) != len(b):
        missing.append(f"{what}: columns or rows differ")
        return math.inf
    worst = 0.0
    for c in a.columns:
        if pd.api.types.is_numeric_dtype(a[c]) and pd.api.types.is_numeric_dtype(b[c]):
            worst = max(worst, rel_diff(a[c].to_numpy(np.float64, na_value=np.nan),
                                        b[c].to_numpy(np.float64, na_value=np.nan)))  # fmt: skip
        elif not a[c].astype(str).equals(b[c].astype(str)):
            missing.append(f"{what}: column {c}")
    return worst


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--reference", type=Path, required=True, help="the checkout to compare to")
    ap.add_argument("--drops", type=int, default=8)
    ap.add_argument("--batch-size", type=int, default=4)
    args = ap.parse_args()
    folders = [str(CACHE / f"guided-short-{k:04d}") for k in range(args.drops)]
    missing: list[str] = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cache = tmp / "cache"
        runs = {
            "reference": run(args.reference, folders, tmp / "ref", cache, args.batch_size),
            "this tree": run(ROOT, folders, tmp / "new", cache, args.batch_size),
        }
        for k, r in runs.items():
            print(f"  {k}: {r['wall_s']:.1f} s wall, {r['cpu_s']:.1f} CPU s")
        ref, new = tmp / "ref", tmp / "new"
        traj = summ = 0.0
        drops = sorted(p.name for p in ref.iterdir() if p.is_dir())
        if drops != sorted(p.name for p in new.iterdir() if p.is_dir()):
            missing.append("the drop folders differ")
        for d in drops:
            files_a = sorted(p.name for p in (ref / d).iterdir())
            files_b = sorted(p.name for p in (new / d).iterdir())
            if files_a != files_b:
                missing.append(f"{d}: files {files_a} vs {files_b}")
            a = pd.read_parquet(ref / d / "trajectory.parquet")
            b = pd.read_parquet(new / d / "trajectory.parquet")
            traj = max(traj, compare_tables(a, b, f"{d}/trajectory.parquet", missing))
            ja = json.loads((ref / d / "summary.json").read_text())
            jb = json.loads((new / d / "summary.json").read_text())
            summ = max(summ, compare_json(ja, jb, f"{d}/summary", missing))
        camp = compare_tables(pd.read_csv(ref / "campaign.csv"), pd.read_csv(new / "campaign.csv"),
                              "campaign.csv", missing)  # fmt: skip
    for m in missing[:20]:
        print("  differs:", m)
    targets = [
        target("trajectory.parquet: largest relative difference", traj, REL_TOL, "", True),
        target("summary.json numbers: largest relative difference", summ, REL_TOL, "", True),
        target("campaign.csv numbers: largest relative difference", camp, REL_TOL, "", True),
        target("keys, strings, files or columns that differ", len(missing), 0, "", True),
    ]
    write_results(__file__, targets, drops=args.drops, batch_size=args.batch_size,
                  runs=runs, differences=missing[:50])  # fmt: skip


if __name__ == "__main__":
    main()
