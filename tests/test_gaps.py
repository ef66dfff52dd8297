"""IMU gap bridging (pdpas_jax._data.gaps): constant-rate increments, marks, limits."""

import dataclasses

import numpy as np
import pandas as pd
import pytest

import pdpas_jax as pj
from pdpas_jax._data.gaps import MAX_BRIDGE_GAP_S, bridge_gaps

RATE = 100.0


def _drop(t, w, f, kind="increments", extra=None):
    cols = (
        ("dthx", "dthy", "dthz", "dvx", "dvy", "dvz")
        if kind == "increments"
        else ("gx", "gy", "gz", "ax", "ay", "az")
    )
    imu = pd.DataFrame({"t": t, **{c: v for c, v in zip(cols, [*w.T, *f.T], strict=True)}})
    for k, v in (extra or {}).items():
        imu[k] = v
    gps = pd.DataFrame(
        {
            "t": [t[0]],
            "lat_deg": [45.0],
            "lon_deg": [7.0],
            "h_m": [100.0],
            "vn": [0.0],
            "ve": [0.0],
            "vd": [0.0],
        }
    )
    s = pj.DropSettings(origin=(45.0, 7.0, 100.0), imu_kind=kind, imu_rate_hz=RATE, kind="flight")
    return pj.Drop(None, s, 0.0, imu, gps)


def _record(gap_from, gap_len, T=20.0):
    t = np.arange(0.0, T, 1.0 / RATE)
    keep = ~((t > gap_from) & (t < gap_from + gap_len))
    return t[keep]


def test_increments_with_integral_dt_bridge_at_constant_rate():
    t = _record(5.0, 2.0)
    rate = np.array([0.1, -0.2, 0.3])  # rad/s, constant: the bridge must reproduce it
    f = np.array([0.0, 0.0, -9.8])
    idt = np.full(t.size, 1.0 / RATE)
    d = _drop(
        t,
        np.tile(rate / RATE, (t.size, 1)),
        np.tile(f / RATE, (t.size, 1)),
        extra={"gyro_integral_dt_s": idt, "accel_integral_dt_s": idt},
    )
    out, gaps = bridge_gaps(d)
    big = [g for g in gaps if not g.small]
    assert len(big) == 1 and big[0].length_s == pytest.approx(2.0, abs=0.02)
    tt = out.imu["t"].to_numpy()
    assert np.diff(tt).max() < 1.5 / RATE
    total = out.imu[["dthx", "dthy", "dthz"]].to_numpy()[1:].sum(axis=0)
    np.testing.assert_allclose(total, rate * (tt[-1] - tt[0]), rtol=1e-9)
    marked = out.imu["gap"].to_numpy()
    assert marked.sum() == pytest.approx(2.0 * RATE, abs=2)
    assert tt[marked].min() > 5.0 and tt[marked].max() < 7.02
    # a constant motion: the bridge's measured error is (numerically) zero
    assert np.all(big[0].sigma_angle_rad < 1e-9)
    assert any("imu.csv" in w and "bridged an IMU gap of 2.0" in w for w in out.warnings)


def test_plain_increments_divide_the_closing_increment():
    t = _record(3.0, 0.5)
    w = np.tile([0.01, 0.0, 0.0], (t.size, 1))
    k = int(np.flatnonzero(np.diff(t) > 0.02)[0]) + 1
    w[k] = 0.01 * round((t[k] - t[k - 1]) * RATE)  # the closing row covers the whole gap
    d = _drop(t, w, np.tile([0.0, 0.0, -0.098], (t.size, 1)))
    out, _ = bridge_gaps(d)
    np.testing.assert_allclose(out.imu["dthx"].sum(), w[:, 0].sum(), rtol=1e-12)
    assert np.allclose(out.imu["dthx"].to_numpy()[1:], 0.01)


def test_rates_interpolated_and_small_gaps_not_marked():
    t = _record(4.0, 0.03)  # two missing samples: small
    w = np.tile([0.0, 0.0, 0.5], (t.size, 1))
    d = _drop(t, w, np.tile([0.0, 0.0, -9.8], (t.size, 1)), kind="rates")
    out, gaps = bridge_gaps(d)
    assert gaps and all(g.small for g in gaps)
    assert not out.imu["gap"].any()
    assert np.allclose(out.imu["gz"], 0.5)
    assert any("small IMU gap" in w for w in out.warnings)


def test_long_gap_is_a_drop_error_naming_the_file_and_row():
    t = _record(5.0, MAX_BRIDGE_GAP_S + 1.0)
    d = _drop(t, np.zeros((t.size, 3)), np.tile([0.0, 0.0, -0.098], (t.size, 1)))
    with pytest.raises(pj.DropError, match="imu.csv") as e:
        bridge_gaps(d)
    assert "longer than the 10 s" in str(e.value)
    assert "row" in str(e.value)


def test_no_gap_comes_back_unchanged():
    t = np.arange(0.0, 2.0, 1.0 / RATE)
    d = _drop(t, np.zeros((t.size, 3)), np.zeros((t.size, 3)))
    out, gaps = bridge_gaps(d)
    assert out is d and gaps == []
    assert dataclasses.is_dataclass(out)


def test_vibrating_rate_is_averaged_and_the_bridge_error_is_its_own():
    """A steady turn under vibration (a multicopter): the rate over a few samples is mostly
    vibration, which a bridge would multiply by the gap's length. The bridge averages over the
    span that the record around the gap shows best, and reports that bridge's error."""
    rng = np.random.default_rng(3)
    t_full = np.arange(0.0, 40.0, 1.0 / RATE)
    turn = np.array([0.0, 0.0, 0.2])  # rad/s, steady
    vib = 0.5 * np.sin(2 * np.pi * 23.0 * t_full)[:, None] * np.array([1.0, 0.7, 0.4])
    w = turn + vib + 0.05 * rng.standard_normal((t_full.size, 3))
    keep = ~((t_full > 20.0) & (t_full < 23.0))
    t, w = t_full[keep], w[keep]
    idt = np.full(t.size, 1.0 / RATE)
    f = np.tile(np.array([0.0, 0.0, -9.8]) / RATE, (t.size, 1))
    d = _drop(t, w / RATE, f, extra={"gyro_integral_dt_s": idt, "accel_integral_dt_s": idt})
    out, gaps = bridge_gaps(d)
    (g,) = [g for g in gaps if not g.small]
    imu = out.imu
    in_gap = (imu["t"] > g.t_start) & (imu["t"] <= g.t_end)
    bridged = imu.loc[in_gap, ["dthx", "dthy", "dthz"]].to_numpy().sum(axis=0)
    true = turn * g.length_s  # the vibration integrates to (almost) nothing over 3 s
    err = np.abs(bridged - true)
    # A 5-sample mean of this rate is off by up to 0.5 rad/s, 1.5 rad over the gap.
    assert err.max() < 0.05
    # The reported sigma is the chosen bridge's error on the record around the gap: small,
    # and not below the error actually made here by much.
    assert np.all(g.sigma_angle_rad < 0.05)
    assert np.all(err < 5.0 * g.sigma_angle_rad + 0.01)
