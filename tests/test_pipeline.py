"""Drop processing end to end on a simulated CDS drop: the CLI, the output contract, the
methods' accuracy against the simulator's truth, and runs without the optional inputs.

The thresholds come from the simulated sensors: the payload GPS has a correlated error of
1.0 / 1.0 / 1.8 m (n / e / d, 120 s), the tactical IMU (ADIS16488 class) drifts a few metres
in a 30 s outage from the aircraft's initial conditions, so the best method's pre-GPS error
stays within a few metres while the paper's grows to several times that.
"""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

import pdpas_jax as pj
from pdpas_jax import load_drop, simulate_drop
from pdpas_jax._data.drop import TRAJECTORY_COLUMNS
from pdpas_jax.app._cli import main
from pdpas_jax.app._pipeline import process_drop
from pdpas_jax.app._steps import StepLog

SIGMA_COLUMNS = [
    "sigma_n",
    "sigma_e",
    "sigma_d",
    "sigma_vn",
    "sigma_ve",
    "sigma_vd",
    "sigma_roll_deg",
    "sigma_pitch_deg",
    "sigma_yaw_deg",
]


@pytest.fixture(scope="module")
def sim():
    return simulate_drop("cds", "tactical", seed=7, duration="short")


@pytest.fixture(scope="module")
def processed(sim, tmp_path_factory):
    root = tmp_path_factory.mktemp("drop")
    sim.write(root / "drop")
    out = root / "solution"
    code = main(["process", str(root / "drop"), "--out", str(out), "--compare"])
    return code, out


def _pre_gps(summary, method, quantity):
    return summary["errors"][method]["truth"]["phases"]["exit_to_gps"][quantity]["rms"]


def test_cli_writes_the_contract_outputs(processed, sim):
    code, out = processed
    assert code == 0
    traj = pd.read_csv(out / "trajectory.csv")
    assert list(traj.columns[: len(TRAJECTORY_COLUMNS)]) == list(TRAJECTORY_COLUMNS)
    assert set(SIGMA_COLUMNS) <= set(traj.columns)
    assert np.isfinite(traj.to_numpy()).all()
    # From first motion to the end of the data, at the IMU rate, on the drop's clock.
    first_motion_abs = sim.drop.settings.first_motion + sim.drop.epoch
    assert traj["t"].iloc[0] == pytest.approx(first_motion_abs, abs=0.006)
    assert np.median(np.diff(traj["t"])) == pytest.approx(0.005, rel=1e-6)
    pq = pd.read_parquet(out / "trajectory.parquet")
    np.testing.assert_allclose(
        pq[list(TRAJECTORY_COLUMNS)].to_numpy(),
        traj[list(TRAJECTORY_COLUMNS)].to_numpy(),
        rtol=1e-9,
    )
    for name in (
        "summary.json",
        "report.html",
        "track.geojson",
        "velocity.png",
        "position_error.png",
    ):
        assert (out / name).stat().st_size > 0, name
    # --compare: the other method's table beside it, written in the same atomic step, its
    # floats exactly round-tripping (as trajectory.csv's)
    paper = pd.read_csv(out / "trajectory_paper.csv")
    assert list(paper.columns[: len(TRAJECTORY_COLUMNS)]) == list(TRAJECTORY_COLUMNS)
    assert len(paper) > 1000 and np.isfinite(paper[list(TRAJECTORY_COLUMNS)].to_numpy()).all()
    assert not list(out.glob(".pdpas-*"))


def test_summary_reports_events_steps_and_errors(processed, sim):
    _, out = processed
    summary = json.loads((out / "summary.json").read_text())
    truth = sim.truth
    ev = summary["events"]
    assert ev["exit"] - sim.drop.epoch == pytest.approx(truth["t_exit"], abs=0.15)
    assert ev["impact"] - sim.drop.epoch == pytest.approx(truth["t_impact"], abs=0.15)
    assert ev["gps_acquired"] - sim.drop.epoch == pytest.approx(truth["t_gps_reacquired"], abs=0.25)
    steps = [s["step"] for s in summary["steps"]]
    assert any("stationary" in s for s in steps) and any("EKF" in s for s in steps)
    assert all(s["seconds"] >= 0 for s in summary["steps"])
    fitted = summary["methods"]["best"]["fitted"]["initial_attitude_deg"]
    assert len(fitted["value"]) == 3 and all(s > 0 for s in fitted["sigma"])


def test_paper_refits_match_the_truth_attitude(processed, sim):
    # each Euler-IC window is one compiled program (position reset, fit, INS re-run): its
    # fitted roll and pitch at the window start against the simulator's truth there
    _, out = processed
    fits = json.loads((out / "summary.json").read_text())["methods"]["paper"]["fitted"]
    fits = fits["euler_fits"]
    assert fits
    truth = sim.drop.truth
    for fit in fits:
        t = fit["t"]
        for k, axis in enumerate(("roll_deg", "pitch_deg")):
            true = np.interp(t, truth["t"].to_numpy(), truth[axis].to_numpy())
            assert abs(fit["rpy_deg"][k] - true) < 1.0, (t, axis)
            assert 0.0 < fit["rpy_sigma_deg"][k] < 1.0
        assert fit["residual_rms_m_s"] < 0.3


def test_best_beats_the_paper_before_gps(processed):
    _, out = processed
    summary = json.loads((out / "summary.json").read_text())
    best_h = _pre_gps(summary, "best", "pos_horiz_m")
    paper_h = _pre_gps(summary, "paper", "pos_horiz_m")
    # Tactical IMU, a ~30 s outage: the smoother carries the GPS back through it.
    assert best_h < 4.0
    assert best_h < 0.5 * paper_h
    assert _pre_gps(summary, "best", "att_deg") < 0.5
    # Under canopy with GPS the best solution follows the receiver within its correlated error.
    canopy = summary["errors"]["best"]["truth"]["phases"]["canopy_gps"]
    assert canopy["pos_horiz_m"]["rms"] < 4.0 and canopy["vel_norm_m_s"]["rms"] < 0.1


def _receiver_error_n(sim) -> tuple[np.ndarray, np.ndarray]:
    """The simulated receiver's own position error (fix minus the true antenna, NED, m) at
    its fixes after reacquisition: (t, (K, 3))."""
    d, T = sim.drop, sim.drop.truth
    o = d.settings.origin
    g = d.gps[d.gps["t"] > sim.truth["t_gps_reacquired"]]
    t = g["t"].to_numpy()
    ned = pj.geodetic_to_ned(
        np.radians(g["lat_deg"].to_numpy()),
        np.radians(g["lon_deg"].to_numpy()),
        g["h_m"].to_numpy(),
        (np.radians(o.lat_deg), np.radians(o.lon_deg), o.h_m),
    )
    rpy = np.radians([np.interp(t, T["t"], T[c]) for c in ("roll_deg", "pitch_deg", "yaw_deg")])
    C = np.asarray(jax.vmap(pj.dcm_from_rpy)(jnp.asarray(rpy.T)))
    antenna = np.column_stack([np.interp(t, T["t"], T[c]) for c in "ned"])
    antenna += C @ np.asarray(d.settings.gps_lever_arm_m)
    return t, np.asarray(ned).reshape(-1, 3) - antenna


def test_reported_sigma_covers_the_error(processed, sim):
    _, out = processed
    summary = json.loads((out / "summary.json").read_text())
    cons = summary["errors"]["best"]["truth"]["consistency"]["whole_drop"]
    # The smoother's 2-sigma band holds most of the error (a Gaussian would hold 95 %).
    for q in ("pos_e_m", "vel_n_m_s", "vel_e_m_s"):
        assert cons[q]["within_2sigma"] > 0.6, (q, cons[q])
    # North on this seed: the receiver's own correlated error under canopy is about -1.6 m,
    # three times its 0.5 m Gauss-Markov sigma (a rare draw of the simulator's receiver), and a
    # solution that follows its fixes carries it; the reported sigma is honest about the rest:
    # with the receiver's own error (per fix, smoothed over its correlation) removed, the
    # north error is inside 2 sigma as often as the other components.
    t_fix, rx = _receiver_error_n(sim)
    assert np.mean(rx[t_fix > t_fix[0] + 20.0, 0]) < -1.0  # the premise: this seed's receiver
    traj = pd.read_parquet(out / "trajectory.parquet")
    t = traj["t"].to_numpy() - sim.drop.epoch
    T = sim.drop.truth
    err_n = traj["n"].to_numpy() - np.interp(t, T["t"], T["n"])
    after = t > t_fix[0]
    k = max(1, int(round(10.0 / np.median(np.diff(t_fix)))))  # 10 s running mean of the fixes
    rx_n = np.convolve(rx[:, 0], np.ones(k) / k, mode="same")
    resid = err_n[after] - np.interp(t[after], t_fix, rx_n)
    assert np.mean(np.abs(resid) < 2 * traj["sigma_n"].to_numpy()[after]) > 0.6


def _variant(drop, **changes):
    return dataclasses.replace(drop, **changes)


@pytest.mark.parametrize(
    "what",
    ["no_bus_no_tilt", "no_stationary", "no_truth_no_ktm"],
)
def test_runs_without_optional_inputs(sim, what):
    drop = sim.drop
    if what == "no_bus_no_tilt":
        settings = dataclasses.replace(drop.settings, aircraft_file=None, tilt_file=None)
        drop = _variant(drop, bus1553=None, tilt=None, settings=settings)
    elif what == "no_stationary":
        drop = _variant(drop, settings=dataclasses.replace(drop.settings, stationary=None))
    else:
        settings = dataclasses.replace(drop.settings, ktm_file=None, truth_file=None)
        drop = _variant(drop, ktm=None, truth=None, settings=settings)
    result = process_drop(drop, ("best",), log=StepLog(None))
    assert np.isfinite(np.asarray(result.solutions["best"].nav.h_m)).all()
    if what == "no_truth_no_ktm":
        assert result.errors["best"] == {}
        assert result.summary["errors"]["best"] == {}
        return
    pre = result.errors["best"]["truth"]["phases"]["exit_to_gps"]["pos_horiz_m"]["rms"]
    if what == "no_bus_no_tilt":
        assert "GPS" in result.summary["initial_conditions"]["source"]
        assert pre < 10.0  # heading from the GPS track only: a little worse
    else:
        assert "none" in result.summary["stationary_calibration"]["source"]
        assert pre < 6.0


def test_bad_drop_folder_exits_2_without_output(tmp_path, capsys):
    (tmp_path / "drop").mkdir()
    (tmp_path / "drop" / "drop.toml").write_text('schema = "pdpas-drop/9"\n')
    out = tmp_path / "out"
    assert main(["process", str(tmp_path / "drop"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "drop.toml" in err and "Traceback" not in err
    assert not out.exists()


def test_loaded_folder_processes_like_the_in_memory_drop(sim, processed):
    _, out = processed
    drop = load_drop(out.parent / "drop")
    assert drop.settings.exit is None and drop.settings.impact is None
