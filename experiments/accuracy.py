"""Accuracy study: the paper's pipeline against the project's best method on the same
simulated drops, for every scenario and IMU preset.

For each (scenario, IMU preset, seed) a short drop is simulated (stationary span, run-in, first
motion, exit, opening, descent, impact; GPS lost from exit for 25-35 s), processed with both
methods, and compared with the simulator's truth over the pre-GPS span (exit to GPS
acquisition): horizontal and vertical position error RMS and total attitude error RMS. Per drop
also: the smoothed position error at first motion next to the initial condition's own error there
(the best method must never be worse than the IC alone), and the share of position errors within
two reported sigmas per phase (pooled per IMU grade: an honest uncertainty covers ~95 %).
The simulator's receiver is the modern one (``GpsModel.modern()``: white 1.0 / 1.0 / 2.0 m n, e, d,
Gauss-Markov 0.5 / 0.5 / 1.0 m over 60 s), named explicitly and written with the results
(``receiver_model``). Per drop and per grade the 2-sigma coverage of the position errors is
given per phase (aircraft: first motion to exit; exit_to_gps; canopy_gps), with the reported
sigmas as the method writes them.

Per drop also the smoothed start's move from the start prior in the spread the model gives it
(``start_update_nis``, ~chi-square of 3 degrees of freedom where the outage model and the start
prior are honest), the descent's own estimate of the start carried back through the outage
against truth (``start_backward_*``), and the chance, under the model's own covariances, that
the smoothed start is worse than its prior (``start_worse_probability``; per grade, the drops
seen worse next to the sum of those chances): ~0.4 for an honest model, so "never worse on any
drop" is not a target a smoother that takes weight from the descent can meet.

Run: ``nice -n 5 python experiments/accuracy.py [--seeds 3] [--quick]`` (3 scenarios x 3 IMU
grades x seeds short drops; ~30 s a drop warm on 2 shared cores, ~15 min in all).
``--first-seed N`` (default 1000) and ``--receiver legacy`` validate on drops the method was not
developed on (written to ``accuracy_seed<N>_<receiver>.json``, the study's file left alone). For
development, ``--drops cds:tactical:1002 ... [--rows rows.json]`` runs only those drops and
prints (and writes) their rows, leaving the results file alone.
Writes ``experiments/results/accuracy.json`` and ``experiments/results/accuracy.png``.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import pdpas_jax as pj  # noqa: E402
from pdpas_jax.app import StepLog, process_drop  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from _common import RESULTS, print_table, target, target_range, write_results  # noqa: E402

SCENARIOS = ("cds", "personnel", "guided")
# The simulator's receiver, named and stated with the results: the floor no INS processing goes
# below is its correlated error at both ends of the outage.
RECEIVER = "modern"
PRESETS = ("tactical", "consumer", "paper")
PHASE = "exit_to_gps"
# chi-square of 3 degrees of freedom, 99.9 %: a smoothed start's move beyond it is a failure of
# the outage's error model or of the start prior (start_update)
START_NIS_GATE = 16.27
START_CARRY_M = 0.1  # m: the start prior carried to first motion (start_update)
FIRST_SEED = 1000  # the study's seeds: FIRST_SEED .. FIRST_SEED + seeds - 1


PHASES = ("aircraft", "exit_to_gps", "canopy_gps")
POS_AXES = ("pos_n_m", "pos_e_m", "pos_d_m")
SIGMA_AXES = ("sigma_n", "sigma_e", "sigma_d")


def _start_errors(result, drop) -> dict:
    """Horizontal and vertical error at first motion: the smoothed best solution, and the
    initial condition alone (carried to first motion with its own velocity: the load rides
    in the aircraft until then)."""
    truth = drop.truth
    fm = drop.settings.first_motion
    r_true = np.array([np.interp(fm, truth["t"], truth[c]) for c in ("n", "e", "d")])
    series = result.errors["best"]["truth"]["series"]
    k = int(np.argmin(np.abs(series["t"].to_numpy() - fm)))
    d_best = series[list(POS_AXES)].to_numpy()[k]
    out = {
        "best_start_horiz_m": float(np.hypot(d_best[0], d_best[1])),
        "best_start_vert_m": float(abs(d_best[2])),
        "best_start_error_ned_m": d_best.tolist(),
        "best_start_sigma_ned_m": [float(series[c].to_numpy()[k]) for c in SIGMA_AXES],
    }
    o = drop.settings.origin
    origin = (np.deg2rad(o.lat_deg), np.deg2rad(o.lon_deg), o.h_m)

    def carried_error(rec) -> np.ndarray:
        """A state record (lat/lon/h, v_n at its time t) carried to first motion, minus truth."""
        r = np.asarray(
            pj.geodetic_to_ned(
                np.deg2rad(rec["lat_deg"]), np.deg2rad(rec["lon_deg"]), rec["h_m"], origin
            )
        )
        return r + np.asarray(rec["v_n_m_s"]) * (fm - (rec["t"] - drop.epoch)) - r_true

    ic = result.summary["initial_conditions"]
    if "lat_deg" in ic:
        d_ic = carried_error(ic)
        out["ic_start_horiz_m"] = float(np.hypot(d_ic[0], d_ic[1]))
        out["ic_start_vert_m"] = float(abs(d_ic[2]))
    else:  # a pipeline that does not report the IC's position
        out["ic_start_horiz_m"] = out["ic_start_vert_m"] = float("nan")
    # The start the best method itself took (the run-in blend of bus and re-broadcast fixes).
    st = result.summary["methods"]["best"]["diagnostics"].get("start")
    if st is not None:
        d_st = carried_error(st)
        out["start_ic_horiz_m"] = float(np.hypot(d_st[0], d_st[1]))
        out["start_ic_vert_m"] = float(abs(d_st[2]))
        out["start_ic_error_ned_m"] = d_st.tolist()
        out["start_ic_sigma_ned_m"] = list(map(float, st["pos_sigma_m"]))
    else:
        out["start_ic_horiz_m"] = out["ic_start_horiz_m"]
        out["start_ic_vert_m"] = out["ic_start_vert_m"]
    return out


def _coverage(result) -> dict:
    """Per phase: samples of the n, e, d position errors within two reported sigmas, and all."""
    cons = result.errors["best"]["truth"].get("consistency", {})
    out = {}
    for phase in PHASES:
        within = total = 0.0
        for q in POS_AXES:
            c = cons.get(phase, {}).get(q)
            if c and c["n"] and c["within_2sigma"] is not None:
                within += c["within_2sigma"] * c["n"]
                total += c["n"]
        out[f"cover_{phase}_within"], out[f"cover_{phase}_n"] = within, total
    # Sum of squared normalised errors (error / reported sigma) of n, e, d per phase: their
    # RMS is 1 for an honest sigma (coverage alone says little on a few drops, whose errors
    # are correlated over the whole outage).
    series = result.errors["best"]["truth"]["series"]
    t = series["t"].to_numpy()
    spans = result.errors["best"]["truth"].get("spans", {})
    for phase in PHASES:
        ss = nn = 0.0
        span = spans.get(phase)
        if span is not None:
            m = (t >= span[0]) & (t <= span[1])
            for q, sc in zip(POS_AXES, ("sigma_n", "sigma_e", "sigma_d"), strict=True):
                if sc in series:
                    z = series[q].to_numpy()[m] / series[sc].to_numpy()[m]
                    z = z[np.isfinite(z)]
                    ss, nn = ss + float(np.sum(z**2)), nn + z.size
        out[f"nees_{phase}_sum"], out[f"nees_{phase}_n"] = ss, nn
    return out


def start_update(row: dict) -> dict:
    """The smoothed start against the start prior: ``d = x_smoothed - x_prior`` per axis (the
    difference of their errors against truth, so truth cancels) over the spread the model
    gives it, ``P_prior - P_smoothed`` (a fixed-interval smoother's update of a Gaussian prior
    has that covariance). ``start_update_nis``: the sum of the three squared ratios, ~chi-square
    of 3 degrees of freedom (mean 3) where the outage's error model and the start prior are
    honest; much larger: the descent's fixes, carried back through the outage, moved the
    start further than either covariance admits."""
    if "start_ic_error_ned_m" not in row:
        return {"start_update_nis": float("nan")}
    d = np.subtract(row["best_start_error_ned_m"], row["start_ic_error_ned_m"])
    spread = np.square(row["start_ic_sigma_ned_m"]) - np.square(row["best_start_sigma_ned_m"])
    # plus the prior carried from its time to first motion with its velocity (~0.05 m/s over
    # the ~2 s pre-roll): where the fixes add nothing the spread is that, not zero
    spread = np.maximum(spread, 0.0) + START_CARRY_M**2
    z2 = d**2 / spread
    out = {"start_update_nis": float(z2.sum()), "start_update_m": d.tolist()}
    out.update(start_backward(row, d, spread))
    return out


#: Draws of the model's own start errors per drop (start_backward's worse-than-prior
#: probability); a fixed generator, so that a re-run writes the same numbers.
START_WORSE_DRAWS = 20000


def start_backward(row: dict, d: np.ndarray, spread: np.ndarray) -> dict:
    """The descent's estimate of the start carried back through the outage, against truth, and
    what the model itself expects of the smoothed start.

    Per axis, with the prior's variance ``P_p`` and the move ``d`` over its spread
    ``P_p - P_s`` (:func:`start_update`), the backward estimate is ``x_b = x_p + d0`` with
    ``d0 = P_p d / (P_p - P_s)`` and variance ``P_b = P_p^2 / (P_p - P_s) - P_p`` (the
    two-filter form, ``pdpas_jax/app/_outage.py``): its error against truth is
    ``start_ic_error + d0``, and ``start_backward_z`` that error over ``sqrt(P_b)`` (RMS 1
    where the outage model is honest). Where the smoother barely moves the start (the
    horizontal of a poor IMU) the spread is mostly the carry term and the numbers say little.

    ``start_worse_probability``: the chance that the smoothed start (3-D) is further from truth
    than its prior, for Gaussian prior and backward errors of exactly the stated covariances
    (independent; the smoothed start their inverse-variance blend). Even for an honest model
    it is far from zero: a blend that takes any weight from the descent is worse than the prior
    alone on every drop whose prior happened to draw a small error (measured: 0.35 / 0.42 /
    0.45 on average for tactical / consumer / paper, the accuracy study's four seed sets)."""
    pp = np.square(np.asarray(row["start_ic_sigma_ned_m"], np.float64))
    e_p = np.asarray(row["start_ic_error_ned_m"], np.float64)
    gain = pp / spread
    e_b = e_p + gain * d
    pb = np.maximum(pp * gain - pp, 1e-12)
    rng = np.random.default_rng(0)
    ep = rng.standard_normal((START_WORSE_DRAWS, 3)) * np.sqrt(pp)
    eb = rng.standard_normal((START_WORSE_DRAWS, 3)) * np.sqrt(pb)
    es = ep + (pp / (pp + pb)) * (eb - ep)
    worse = np.linalg.norm(es, axis=1) > np.linalg.norm(ep, axis=1)
    return {
        "start_backward_error_ned_m": e_b.tolist(),
        "start_backward_sigma_ned_m": np.sqrt(pb).tolist(),
        "start_backward_z": (e_b / np.sqrt(pb)).tolist(),
        "start_worse_probability": float(worse.mean()),
    }


def one_drop(scenario: str, preset: str, seed: int, receiver: str = RECEIVER) -> dict:
    sim = pj.simulate_drop(scenario, preset, seed=seed, duration="short", receiver=receiver)
    log = StepLog(None)
    result = process_drop(sim.drop, ("paper", "best"), log=log)
    row = {
        "scenario": scenario,
        "imu": preset,
        "seed": seed,
        "gps_outage_s": sim.truth["t_gps_reacquired"] - sim.truth["t_exit"],
    }
    row["events_found"] = PHASE in result.errors["best"]["truth"]["phases"]
    for m in ("paper", "best"):
        q = result.errors[m]["truth"]["phases"].get(PHASE)
        if q is None:  # exit or GPS acquisition not detected: counted as a failure, not hidden
            row[f"{m}_horiz_m"] = row[f"{m}_vert_m"] = row[f"{m}_att_deg"] = float("nan")
            continue
        row[f"{m}_horiz_m"] = q["pos_horiz_m"]["rms"]
        row[f"{m}_vert_m"] = q["pos_vert_m"]["rms"]
        row[f"{m}_att_deg"] = q["att_deg"]["rms"]
    row.update(_start_errors(result, sim.drop))
    row.update(start_update(row))
    row.update(_coverage(result))
    diag = result.summary["methods"]["best"]["diagnostics"]
    row["gate_lifted"] = bool(diag.get("gate_lifted"))
    # the outage model's scale fitted to the drop (1: the datasheet model; nan: not tested)
    row["outage_scale"] = float((diag.get("outage_model") or {}).get("scale", float("nan")))
    # the filter's own start test (_outage.start_test) of the datasheet model's pass and of the
    # pass taken: the move at the filter's start (t0, not first motion) over P_p - P_s there,
    # ~chi-square of 3 degrees of freedom (mean 3) where the outage model and the prior are honest
    trace = (diag.get("outage_model") or {}).get("trace") or [{}]
    row["start_nis_datasheet"] = float(trace[0].get("start_nis", float("nan")))
    taken = [t for t in trace if t.get("scale") == row["outage_scale"]] or [{}]
    row["start_nis_taken"] = float(taken[0].get("start_nis", float("nan")))
    # IMU rows clipped at the sensor's range (gyro + accel, all axes; app/_saturation.py) and
    # the lost rotation the best method put back (deg, its last relinearisation's first event)
    clip = diag.get("imu_clipping") or {}
    row["imu_clipped_rows"] = int(
        sum(sum(clip.get(k, {}).get("clipped_rows", [0])) for k in ("gyro", "accel"))
    )
    row["clip_put_back_deg"] = [sum(b) for b in clip.get("put_back_deg", [])]
    row["best_seconds"] = sum(s["seconds"] for s in log.steps if s["step"].startswith("best:"))
    return row


def _z_rms(zs: list) -> list[float]:
    """RMS per axis of per-drop (3,) normalised errors (None where a drop has none)."""
    z = np.array([x for x in zs if x is not None], np.float64).reshape(-1, 3)
    return [round(float(v), 3) for v in np.sqrt(np.nanmean(np.square(z), axis=0))]


def _worse(row: dict, key: str) -> bool:
    """The smoothed start (3-D) further from truth than ``key``'s (``start_ic``: the run-in
    blend; ``ic_start``: the 1553 initial condition)."""
    return bool(
        np.isfinite(row[f"{key}_horiz_m"])
        and np.hypot(row["best_start_horiz_m"], row["best_start_vert_m"])
        > np.hypot(row[f"{key}_horiz_m"], row[f"{key}_vert_m"])
    )


def figure(rows: list[dict], path: Path) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 4.2), dpi=110)
    axes = fig.subplots(1, 3)
    labels = [f"{s}\n{p}" for s in SCENARIOS for p in PRESETS]
    x = np.arange(len(labels))
    for ax, (key, unit) in zip(
        axes, (("horiz_m", "m"), ("vert_m", "m"), ("att_deg", "deg")), strict=True
    ):
        for offset, m, color in ((-0.18, "paper", "tab:red"), (0.18, "best", "tab:blue")):
            med = []
            for s in SCENARIOS:
                for p in PRESETS:
                    v = [r[f"{m}_{key}"] for r in rows if r["scenario"] == s and r["imu"] == p]
                    med.append(np.sqrt(np.mean(np.square(v))) if v else np.nan)
                    ax.scatter(
                        np.full(len(v), x[len(med) - 1] + offset), v, s=8, color=color, alpha=0.5
                    )
            ax.bar(x + offset, med, width=0.34, color=color, alpha=0.35, label=m)
        ax.set_xticks(x, labels, fontsize=7)
        ax.set_yscale("log")
        ax.set_ylabel(f"RMS over exit..GPS ({unit})")
        ax.set_title(
            {
                "horiz_m": "horizontal position",
                "vert_m": "vertical position",
                "att_deg": "attitude",
            }[key]
        )
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Pre-GPS error, paper pipeline vs best (bars: RMS over seeds; dots: drops)")
    fig.tight_layout()
    fig.savefig(path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="2 seeds (a smoke run)")
    ap.add_argument(
        "--first-seed",
        type=int,
        default=FIRST_SEED,
        help=f"seeds first-seed .. first-seed + seeds - 1 (default {FIRST_SEED}, the study's); "
        "other seeds validate a change on drops it was not developed on: the results go to "
        "experiments/results/accuracy_seed<first-seed>_<receiver>.json",
    )
    ap.add_argument(
        "--receiver",
        default=RECEIVER,
        choices=("modern", "legacy"),  # the named receivers, GpsModel.modern() / .legacy()
        help=f"the simulator's GPS receiver (default {RECEIVER}); another one writes its own "
        "results file, as --first-seed",
    )
    ap.add_argument("--imu", nargs="+", default=list(PRESETS), choices=PRESETS)
    ap.add_argument(
        "--drops",
        nargs="+",
        metavar="SCENARIO:IMU:SEED",
        help="only these drops (e.g. cds:tactical:1002), for development: the per-drop rows "
        "are printed and written to --rows, experiments/results/accuracy.json is left alone",
    )
    ap.add_argument("--rows", type=Path, help="with --drops: write the per-drop rows here")
    args = ap.parse_args()
    presets = tuple(args.imu)
    n_seeds = 2 if args.quick else args.seeds
    if args.drops:
        plan = []
        for spec in args.drops:
            scenario, preset, seed = spec.split(":")
            if scenario not in SCENARIOS or preset not in PRESETS:
                ap.error(f"--drops {spec}: scenario in {SCENARIOS}, IMU in {PRESETS}")
            plan.append((scenario, preset, int(seed)))
    else:
        plan = [
            (s, p, args.first_seed + k) for s in SCENARIOS for p in presets for k in range(n_seeds)
        ]
    rows = []
    t0 = time.perf_counter()
    total = len(plan)
    for scenario, preset, seed in plan:
        rows.append(one_drop(scenario, preset, seed, args.receiver))
        r = rows[-1]
        print(
            f"[{len(rows):3d}/{total}] {scenario:9s} {preset:8s} seed {seed:4d}: "
            f"horiz paper {r['paper_horiz_m']:7.2f} best {r['best_horiz_m']:6.2f} m, "
            f"vert paper {r['paper_vert_m']:6.2f} best {r['best_vert_m']:6.2f} m; "
            f"start h/v best {r['best_start_horiz_m']:4.2f}/{r['best_start_vert_m']:4.2f}"
            f" run-in IC {r['start_ic_horiz_m']:4.2f}/{r['start_ic_vert_m']:4.2f}"
            f" bus IC {r['ic_start_horiz_m']:4.2f}/{r['ic_start_vert_m']:4.2f} m; cover "
            + "/".join(
                f"{100 * r[f'cover_{ph}_within'] / max(r[f'cover_{ph}_n'], 1):3.0f}"
                for ph in PHASES
            )
            + f" % ({time.perf_counter() - t0:5.0f} s)",
            flush=True,
        )
    if args.drops:
        if args.rows is not None:
            args.rows.write_text(json.dumps(rows, indent=2, default=float))
        return
    summary = []
    targets = []
    goals = {"tactical": (1.0, 0.6), "consumer": (1.5, 1.0), "paper": (3.0, 3.0)}

    def rms(key, sel):
        return float(np.sqrt(np.nanmean([r[key] ** 2 for r in sel])))

    for preset in presets:
        sel = [r for r in rows if r["imu"] == preset]
        by = {s: [r for r in sel if r["scenario"] == s] for s in SCENARIOS}
        ratio_h = max(rms("best_horiz_m", by[s]) / rms("paper_horiz_m", by[s]) for s in SCENARIOS)
        ratio_v = max(rms("best_vert_m", by[s]) / rms("paper_vert_m", by[s]) for s in SCENARIOS)
        cover = {}
        for phase in PHASES:
            n = sum(r[f"cover_{phase}_n"] for r in sel)
            cover[phase] = sum(r[f"cover_{phase}_within"] for r in sel) / n if n else float("nan")
            nn = sum(r[f"nees_{phase}_n"] for r in sel)
            ss = sum(r[f"nees_{phase}_sum"] for r in sel)
            cover[f"z_{phase}"] = float(np.sqrt(ss / nn)) if nn else float("nan")
        summary.append(
            {
                "imu": preset,
                "drops_without_events": sum(not r["events_found"] for r in sel),
                "paper_horiz_m": rms("paper_horiz_m", sel),
                "best_horiz_m": rms("best_horiz_m", sel),
                "paper_vert_m": rms("paper_vert_m", sel),
                "best_vert_m": rms("best_vert_m", sel),
                "paper_att_deg": rms("paper_att_deg", sel),
                "best_att_deg": rms("best_att_deg", sel),
                "best_start_horiz_m": rms("best_start_horiz_m", sel),
                "ic_start_horiz_m": rms("ic_start_horiz_m", sel),
                "best_start_vert_m": rms("best_start_vert_m", sel),
                "ic_start_vert_m": rms("ic_start_vert_m", sel),
                "start_ic_horiz_m": rms("start_ic_horiz_m", sel),
                "start_ic_vert_m": rms("start_ic_vert_m", sel),
                # the smoothed start's move from its prior against the spread the model gives
                # it (start_update: ~3 on average where the outage model is honest)
                "start_update_nis_mean": float(np.nanmean([r["start_update_nis"] for r in sel])),
                "start_update_nis_over_gate": sum(
                    r["start_update_nis"] > START_NIS_GATE for r in sel
                ),
                # the descent's start through the outage against truth (start_backward): RMS of
                # error / sigma per axis n, e, d (1 where the outage model is honest)
                "start_backward_z_rms": _z_rms([r.get("start_backward_z") for r in sel]),
                "start_nis_datasheet_mean": float(
                    np.nanmean([r["start_nis_datasheet"] for r in sel])
                ),
                "start_nis_taken_mean": float(np.nanmean([r["start_nis_taken"] for r in sel])),
                # drops whose smoothed start is worse than its prior: seen, and expected of the
                # model's own covariances (the sum of start_worse_probability)
                "starts_worse_than_prior": sum(_worse(r, "start_ic") for r in sel),
                "starts_worse_than_prior_expected": float(
                    np.nansum([r.get("start_worse_probability", np.nan) for r in sel])
                ),
                "cover_aircraft": cover["aircraft"],
                "cover_exit_to_gps": cover["exit_to_gps"],
                "cover_canopy_gps": cover["canopy_gps"],
                "z_rms_aircraft": cover["z_aircraft"],
                "z_rms_exit_to_gps": cover["z_exit_to_gps"],
                "z_rms_canopy_gps": cover["z_canopy_gps"],
                "worst_ratio_horiz": ratio_h,
                "worst_ratio_vert": ratio_v,
            }
        )
        h_goal, v_goal = goals[preset]
        for s in SCENARIOS:
            targets.append(
                target(
                    f"{preset} {s}: pre-GPS horizontal RMS",
                    rms("best_horiz_m", by[s]),
                    h_goal,
                    "m",
                    True,
                )
            )
            targets.append(
                target(
                    f"{preset} {s}: pre-GPS vertical RMS",
                    rms("best_vert_m", by[s]),
                    v_goal,
                    "m",
                    True,
                )
            )
        targets.append(
            target_range(
                f"{preset}: pooled 2-sigma coverage of position, exit..GPS",
                100 * cover["exit_to_gps"],
                80.0,
                99.5,
                "%",
            )
        )
        targets.append(
            target(f"{preset}: best/paper horizontal (worst scenario)", ratio_h, 0.25, "x", True)
        )
    targets.append(
        target(
            "smoothed position at first motion, horizontal RMS over the study",
            rms("best_start_horiz_m", rows),
            1.0,
            "m",
            True,
        )
    )
    for key, label in (
        ("ic_start", "the 1553 initial condition alone"),
        ("start_ic", "its own start (run-in blend) alone"),
    ):
        worse = [r for r in rows if _worse(r, key)]
        targets.append(
            target(
                f"drops whose smoothed start (3-D) is worse than {label}",
                float(len(worse)),
                0.0,
                "drops",
                True,
            )
        )
    print()
    print_table(summary, list(summary[0].keys()))
    RESULTS.mkdir(parents=True, exist_ok=True)
    study = args.first_seed == FIRST_SEED and args.receiver == RECEIVER
    name = "accuracy" if study else f"accuracy_seed{args.first_seed}_{args.receiver}"
    figure(rows, RESULTS / f"{name}.png")
    write_results(
        f"{name}.py",
        targets,
        per_preset=summary,
        drops=rows,
        phase=PHASE,
        seeds=n_seeds,
        first_seed=args.first_seed,
        seconds=time.perf_counter() - t0,
        receiver_model=getattr(pj.GpsModel, args.receiver)().describe(),
        best_seconds_median=float(np.median([r["best_seconds"] for r in rows[1:] or rows])),
    )


if __name__ == "__main__":
    main()
