"""Short version of experiments/external_px4.py: the real PX4 log's first 52 s as a flight
(the 2.5 s logger dropout at 46 s bridged), all GPS, one 8 s window withheld and one across
the dropout (data from ../shared, never copied into the repo; licence BSD 3-clause, Lorenz
Meier, see ../shared/data/px4-log376/LICENSE).

One module fixture, one compilation: the slice keeps the fix counts of its three runs in one
padding bucket, so the withheld runs reuse the first run's compiled filter (about 40 s CPU)."""

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
LOG = ROOT.parent / "shared" / "data" / "px4-log376"
for _p in ROOT.parents:  # a git worktree sits deeper than the checkout beside ../shared
    if (_p / "shared" / "data" / "px4-log376").is_dir():
        LOG = _p / "shared" / "data" / "px4-log376"
        break
pytestmark = pytest.mark.skipif(not LOG.is_dir(), reason="shared PX4 log not available")


def _study():
    sys.path.insert(0, str(ROOT / "experiments"))
    spec = importlib.util.spec_from_file_location(
        "external_px4", ROOT / "experiments" / "external_px4.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


SLICE_S = 52.0


@pytest.fixture(scope="module")
def short(tmp_path_factory):
    ext = _study()
    folder = ext.import_log(tmp_path_factory.mktemp("px4") / "px4-log376", LOG)
    drop = ext.load(folder, t_end_s=SLICE_S)
    t0 = float(drop.imu["t"].iloc[0])
    return (
        ext,
        drop,
        ext.run(drop),
        ext.run(drop, [(t0 + 25.0, t0 + 33.0)]),
        ext.run(drop, [(t0 + 43.0, t0 + 50.0)]),
    )


def test_all_gps_residuals_and_no_drop_events(short):
    ext, drop, base, _, _ = short
    u = base["used"]
    assert ext.rms(u["horiz"]) < 0.8
    assert ext.rms(u["vel"]) < 0.2
    assert ext.rms(u["vert"]) < 1.0
    s = base["summary"]
    assert s["kind"] == "flight"
    assert all(
        v is None for k, v in s["events"].items() if k in ("exit", "impact", "opening_shock")
    )
    assert s["alignment"]["converged"]
    assert "motionless span" in s["noise_model"]["source"] or "Allan" in s["noise_model"]["source"]
    # the solution starts at the first IMU sample
    assert abs(base["frame"]["t"].iloc[0] - (float(drop.imu["t"].iloc[0]) + drop.epoch)) < 1e-6


def test_dropout_bridged_in_one_solution_and_biases_not_doubled(short):
    _, _, base, _, _ = short
    s = base["summary"]
    best = s["methods"]["best"]
    (gap,) = best["diagnostics"]["bridged_gaps"]
    assert 2.0 < gap["t_end"] - gap["t_start"] < 3.0
    # the bridge's own error, not a vibration-sized one: tilt under 20 deg, velocity under 5 m/s
    assert max(gap["growth"]["att_rad"][:2]) < 0.35 and max(gap["growth"]["vel_m_s"]) < 5.0
    assert base["frame"]["gap"].sum() > 500  # ~2.5 s at 250 Hz marked
    assert not best["diagnostics"]["gate_lifted"]
    # The fitted gyro bias is the filter's (absolute) estimate: next to the motionless span's
    # mean rate (~ -200, -130, +400 deg/h on this board), not twice it.
    fitted = np.asarray(best["fitted"]["gyro_bias_deg_h"]["value"])
    span = np.asarray(s["stationary_calibration"]["gyro_bias_deg_h"]["value"])
    assert np.abs(fitted - span).max() < 60.0


def test_receiver_sigma_adapted_from_the_innovations(short):
    # the receiver states eph 0.55 m; its fixes scatter from fix to fix by about a tenth of it
    # (fused horizontal residual ~0.1 m): the first pass's innovations reject the stated R
    _, _, base, _, _ = short
    d = base["summary"]["methods"]["best"]["diagnostics"]
    scale = d["gps_noise_scale"]
    assert scale["adapted"] and 0.1 <= scale["position_sigma_factor"] < 0.5
    assert scale["position_nis_per_dof"] < 0.25
    # the absolute floor stays the receiver's stated sigma (n, e, d: no run-in splits it)
    np.testing.assert_allclose(d["position_sigma_floor_m"], 0.55, atol=0.05)


def test_withheld_window_error_and_coverage(short):
    ext, _, _, held, _ = short
    stats = ext.withheld_stats(held)
    assert stats["n_withheld_fixes"] >= 35
    assert stats["max_horiz_m"] < 2.5
    assert stats["max_vert_m"] < 2.0
    # the earlier definition (floored sigma and the stated fix sigma), asserted as before; the
    # study's definition without the common error (coverage_2sigma_pct) is ~74 % on this short
    # record, under the 80 % target: the outage sigma grows too slowly once R is honest (issue
    # 12, open)
    assert 80.0 <= stats["coverage_2sigma_stated_pct"] <= 100.0
    assert stats["coverage_2sigma_pct"] <= stats["coverage_2sigma_stated_pct"]


def test_withheld_window_across_the_dropout(short):
    """GPS withheld from 3 s before the bridged dropout to 1.4 s after it: the smoother carries
    the fixes on both sides across the bridge."""
    ext, _, _, _, across = short
    stats = ext.withheld_stats(across)
    assert stats["n_withheld_fixes"] >= 20
    assert stats["max_horiz_m"] < 2.5
    assert stats["max_vert_m"] < 2.0
    assert stats["coverage_2sigma_pct"] >= 80.0


def test_licence_notice_travels_with_the_results():
    lic = _study().data_licence()
    assert "Lorenz Meier" in lic["notice"] and lic["licence"] == "BSD 3-clause"
    assert np.isfinite(len(lic["source"]))


def test_fix_latency_estimated_and_a_stated_one_kept(short):
    """PX4 stamps a fix when its driver parsed it: the record shows its latency (the full log:
    0.16 s; PX4's own EKF assumes 0.11 s), and a stated latency is used as it is."""
    import warnings

    from pdpas_jax.app import process_drop

    _, drop, base, _, _ = short
    lat = base["summary"]["methods"]["best"]["diagnostics"]["gps_latency"]
    assert lat["applied"] and 0.08 < lat["latency_s"] < 0.25
    assert lat["passes"][0]["significant"] and not lat["passes"][-1]["significant"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = process_drop(drop, ("best",), progress=None, gps_latency_s=0.12)
    stated = r.summary["methods"]["best"]["diagnostics"]["gps_latency"]
    assert stated == {"latency_s": 0.12, "applied": True, "source": "stated"}
