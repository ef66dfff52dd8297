"""The operational estimator on flights: a record with no aircraft phase (NaveGo's synthetic
flight, with truth) and the real PX4 log 376 with its logger dropouts (data from ../shared,
never copied into the repo; PX4 log: BSD 3-clause, Lorenz Meier, see
../shared/data/px4-log376/LICENSE).

A flight starts as processing starts it (the heading found in flight by the yaw bank), from
the data up to the time the heading is known only (a live run buffers until then); its
bridged IMU dropouts grow the covariance by the bridge's measured error as the state reaches
them (without that growth the filter diverges across the PX4 log's 2.8 s dropout)."""

import dataclasses
import warnings
from pathlib import Path

import jax
import numpy as np
import pytest

import pdpas_jax as pj
from pdpas_jax._data.gaps import bridge_gaps
from pdpas_jax._data.importers import import_navego
from pdpas_jax.app._cli import main
from pdpas_jax.app._realtime import RealtimeEstimator, errors_against_truth, replay, replay_inputs

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
for _p in ROOT.parents:  # a git worktree sits deeper than the checkout beside ../shared
    if (_p / "shared" / "data").is_dir():
        SHARED = _p / "shared" / "data"
        break
NAVEGO = SHARED / "navego-synthetic"
PX4 = SHARED / "px4-log376"
SLICE_S = 60.0  # the PX4 log's first 60 s: its 2.8 s dropout at 46 s inside, with 11 s after it


def _cut(drop, seconds: float):
    t0 = float(drop.imu["t"].iloc[0])
    return dataclasses.replace(
        drop,
        imu=drop.imu[drop.imu["t"] <= t0 + seconds].reset_index(drop=True),
        gps=drop.gps[drop.gps["t"] <= t0 + seconds].reset_index(drop=True),
    )


def _rows(outs):
    return jax.tree.map(lambda *xs: np.concatenate(xs), *(o.rows for o in outs))


@pytest.fixture(scope="module")
def px4(tmp_path_factory):
    if not PX4.is_dir():
        pytest.skip("shared PX4 log not available")
    folder = tmp_path_factory.mktemp("px4") / "px4-log376"
    assert main(["import", "px4", str(PX4), "--out", str(folder)]) == 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        drop = _cut(pj.load_drop(folder, allow_gaps=True), SLICE_S)
        drop, gaps = bridge_gaps(drop)
    runs = {}
    for name, g in (("grown", gaps), ("not grown", ())):
        est = RealtimeEstimator.from_drop(drop, chunk_s=1.0, gaps=g)
        imu, fixes = replay_inputs(drop, est)
        runs[name] = (est, replay(est, imu, fixes), fixes)
    return folder, drop, gaps, runs


def _fix_residuals(est, outs, fixes):
    """Horizontal distance of the estimate (at each fix's time) from the fix, m."""
    rows = _rows(outs)
    r = np.asarray(pj.geodetic_to_ned(rows.nav.lat_rad, rows.nav.lon_rad, rows.nav.h_m, est.origin))
    g = np.asarray(pj.geodetic_to_ned(fixes.lat_rad, fixes.lon_rad, fixes.h_m, est.origin))
    at = np.stack([np.interp(fixes.t, rows.nav.t, r[:, i]) for i in range(2)], axis=1)
    return np.asarray(fixes.t), np.hypot(*(at - g[:, :2]).T)


def test_px4_dropout_bridged_and_the_covariance_grown(px4):
    _, drop, gaps, runs = px4
    big = [g for g in gaps if not g.small]
    assert len(big) == 1 and 2.0 < big[0].length_s < 3.5
    est, outs, fixes = runs["grown"]
    assert est.kind == "flight" and est.gaps_inflated == 1
    applied = sum(o.fixes_applied for o in outs)
    assert applied >= len(fixes.t) - 2  # every fix after the dropout is taken
    t, h = _fix_residuals(est, outs, fixes)
    after = (t > big[0].t_end) & (t < big[0].t_end + 5.0)
    assert after.sum() >= 20
    assert float(np.sqrt(np.mean(h[after] ** 2))) < 1.0
    assert float(np.sqrt(np.mean(h**2))) < 0.5
    # the same run without the growth: the gate rejects the fixes after the dropout and the
    # estimate walks away from them
    est0, outs0, _ = runs["not grown"]
    assert est0.gaps_inflated == 0
    rejected0 = sum(o.fixes_rejected for o in outs0)
    _, h0 = _fix_residuals(est0, outs0, fixes)
    assert rejected0 > 20 and float(np.sqrt(np.mean(h0[after] ** 2))) > 3.0


def test_px4_start_uses_nothing_after_the_heading_is_known(px4):
    _, drop, gaps, _ = px4
    est = RealtimeEstimator.from_drop(drop, chunk_s=1.0, gaps=gaps)  # not run yet
    t0 = float(drop.imu["t"].iloc[0])
    assert est.state_t == pytest.approx(t0, abs=0.01)
    assert t0 + 5.0 < est.ready_t < t0 + 45.0  # the bank held the heading within the slice
    # a record cut 0.5 s after that time gives the same start
    cut = _cut(drop, est.ready_t - t0 + 0.5)
    early = RealtimeEstimator.from_drop(cut, chunk_s=1.0)
    assert early.ready_t == pytest.approx(est.ready_t, abs=1e-9)
    a, b = early.filter_state, est.filter_state
    np.testing.assert_allclose(np.asarray(a.cov), np.asarray(b.cov), rtol=1e-12, atol=0)
    for x, y in zip(jax.tree.leaves(a.nav), jax.tree.leaves(b.nav), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-12, atol=0)


def test_cli_replay_of_the_px4_flight(px4, capsys):
    folder = px4[0]
    assert main(["replay", str(folder)]) == 0
    out = capsys.readouterr().out
    assert "IMU dropouts bridged" in out and "heading known at" in out
    assert "exit detected" not in out and "0 rejected" in out


@pytest.mark.skipif(not (NAVEGO / "ref.mat").is_file(), reason="NaveGo data not available")
def test_navego_flight_against_truth():
    drop = _cut(import_navego(NAVEGO, imu="imu2"), 150.0)
    est = RealtimeEstimator.from_drop(drop, chunk_s=1.0)
    assert est.kind == "flight"  # no aircraft phase: started as a flight
    imu, fixes = replay_inputs(drop, est)
    outs = replay(est, imu, fixes)
    assert sum(o.fixes_applied for o in outs) >= len(fixes.t) - 5
    table = errors_against_truth(est, outs, drop.truth)
    assert "aircraft" not in table
    gps = table["gps"]
    # the fixes' stated sigma is 5 m per horizontal axis: the filter must do far better
    assert gps["horiz_rms_m"] < 1.5
    assert min(gps["within_3sigma_n"], gps["within_3sigma_e"]) > 0.9


@pytest.mark.skipif(not (NAVEGO / "ref.mat").is_file(), reason="NaveGo data not available")
def test_stated_fix_latency_fused_at_the_measurement_time():
    """NaveGo's fixes stamped 0.25 s late (a logger's delay): fused at their stamps the filter
    walks off (the gate rejects them); with the latency stated each is fused at its
    measurement time, the filter 0.25 s behind the newest sample and its output predicted
    forward to it: as good as the true stamps."""
    drop = _cut(import_navego(NAVEGO, imu="imu2"), 120.0)
    lag = 0.25
    late = dataclasses.replace(drop, gps=drop.gps.assign(t=drop.gps["t"] + lag))

    def run(d, delay):
        est = RealtimeEstimator.from_drop(d, chunk_s=1.0, fix_delay_s=delay)
        imu, fixes = replay_inputs(d, est)
        outs = replay(est, imu, fixes)
        tt = d.truth["t"].to_numpy()
        e = [
            o.r_t[:2] - [np.interp(float(o.state.t), tt, d.truth[c].to_numpy()) for c in "ne"]
            for o in outs
        ]
        h = float(np.sqrt(np.mean(np.sum(np.square(e), axis=1))))  # the output, per chunk
        return est, outs, h, errors_against_truth(est, outs, d.truth)["gps"]["horiz_rms_m"]

    est0, _, out0, rows0 = run(drop, 0.0)
    est1, outs1, out1, rows1 = run(late, lag)
    _, outs2, out2, rows2 = run(late, 0.0)
    # the output is at the newest sample, the filter's own state the delay behind it
    assert float(outs1[-1].state.t) == pytest.approx(est1.state_t)
    assert est1.state_t - est1.horizon_t == pytest.approx(lag, abs=0.01)
    assert est0.state_t == est0.horizon_t
    assert rows1 < 1.1 * rows0 and out1 < 1.1 * out0
    assert rows2 > 3.0 * rows0 and sum(o.fixes_rejected for o in outs2) > 100


def test_cli_replay_with_a_stated_latency(px4, capsys):
    folder = px4[0]
    assert main(["replay", str(folder), "--gps-latency", "0.15"]) == 0
    out = capsys.readouterr().out
    assert "stamp - 0.15 s" in out and "0 rejected" in out
    with pytest.raises(SystemExit) as e:
        main(["replay", str(folder), "--gps-latency", "-1"])
    assert e.value.code == 2
