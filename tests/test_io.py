"""Drop-folder I/O: exact write -> read round trips (CSV and Parquet), solutions, atomic writes."""

from __future__ import annotations

import dataclasses
import json
import os
import pickle
import tomllib

import numpy as np
import pandas as pd
import pytest

from pdpas_jax._core.errors import DropError
from pdpas_jax._data import io as _io
from pdpas_jax._data.drop import Drop, DropSettings, Origin, TargetSettings
from pdpas_jax._data.io import load_drop, write_drop, write_solution

EPOCH = 604000.0  # s: GPS seconds of week, where float64 resolves ~1.2e-10 s
T0_NS = 123_456_789  # first IMU sample, ns after EPOCH: exercises the 1e-9 s digit


def make_drop(kind: str = "increments", rate_hz: float = 100.0, duration: float = 30.0, seed=0):
    """A synthetic drop with every table, full-precision random values and times at ~6e5 s."""
    rng = np.random.default_rng(seed)
    n = int(duration * rate_hz) + 1
    t_ns = T0_NS + np.arange(n, dtype=np.int64) * round(1e9 / rate_hz)
    t = (EPOCH + t_ns / 1e9) - EPOCH  # relative, exactly representable on the absolute clock
    w = rng.normal(0.0, 0.2, (n, 3))  # rad/s
    f = np.array([0.3, -0.2, -9.8]) + rng.normal(0.0, 0.1, (n, 3))  # m/s^2
    if kind == "increments":
        dt = 1.0 / rate_hz
        imu = pd.DataFrame({"t": t})
        for c, k in zip(("dthx", "dthy", "dthz", "dvx", "dvy", "dvz"), range(6), strict=True):
            imu[c] = (w if k < 3 else f)[:, k % 3] * dt
    else:
        imu = pd.DataFrame({"t": t})
        for c, k in zip(("gx", "gy", "gz", "ax", "ay", "az"), range(6), strict=True):
            imu[c] = (w if k < 3 else f)[:, k % 3]

    def times(hz):
        m = int((duration - 0.5) * hz)
        tt = 0.2 + np.arange(m) / hz + 1e-7 * rng.random(m)
        return (EPOCH + tt) - EPOCH  # representable on the absolute clock, so exact round trip

    def geo(tt):
        m = len(tt)
        return {
            "t": tt,
            "lat_deg": 32.84 + 1e-3 * rng.standard_normal(m),
            "lon_deg": -114.39 + 1e-3 * rng.standard_normal(m),
            "h_m": 1000.0 + 10.0 * rng.standard_normal(m),
            "vn": rng.standard_normal(m),
            "ve": rng.standard_normal(m),
            "vd": rng.standard_normal(m),
        }

    gps = pd.DataFrame(geo(times(10.0)))
    gps["pos_sigma_m"] = 1.0 + rng.random(len(gps))
    gps["vel_sigma_m_s"] = 0.1 + 0.1 * rng.random(len(gps))
    bus = pd.DataFrame(geo(times(10.0)))
    bus["roll_deg"] = rng.normal(0, 2, len(bus))
    bus["pitch_deg"] = rng.normal(3, 1, len(bus))
    bus["heading_deg"] = rng.uniform(0, 360, len(bus))
    tt = times(1.0)
    tilt = pd.DataFrame({"t": tt, "roll_deg": rng.normal(0, 1, len(tt)), "pitch_deg": 3 + tt})
    tt = times(20.0)
    ktm = pd.DataFrame({"t": tt, **{c: rng.normal(0, 100, len(tt)) for c in ("n", "e", "d")}})
    for c in ("roll_deg", "pitch_deg", "yaw_deg"):
        ktm[c] = rng.uniform(-80, 80, len(tt))
    truth = pd.DataFrame(geo(times(50.0)))
    for c in ("n", "e", "d"):
        truth[c] = rng.normal(0, 100, len(truth))
    for c in ("roll_deg", "pitch_deg", "yaw_deg"):
        truth[c] = rng.uniform(-80, 80, len(truth))
    truth = truth[["t", "lat_deg", "lon_deg", "h_m", "n", "e", "d", "vn", "ve", "vd"]].join(
        truth[["roll_deg", "pitch_deg", "yaw_deg"]]
    )
    settings = DropSettings(
        name="synthetic-01",
        first_motion=10.25,
        exit=15.5,
        impact=29.0,
        origin=Origin(32.84, -114.39, 65.0),
        imu_kind=kind,
        imu_rate_hz=rate_hz,
        gyro_arw_deg_rt_h=0.3,
        gyro_bias_instability_deg_h=6.0,
        accel_vrw_m_s_rt_h=0.06,
        accel_bias_instability_mg=0.1,
        gps_lever_arm_m=(0.0, 0.0, -0.5),
        aircraft_file="bus1553.csv",
        antenna_to_load_station_m=(-8.0, 0.0, 3.0),
        tilt_file="tilt.csv",
        stationary=(1.0, 9.5),
        ktm_file="ktm.csv",
        truth_file="truth.csv",
    )
    return Drop(None, settings, EPOCH, imu, gps, bus, tilt, ktm, truth)


def assert_same_drop(a: Drop, b: Drop, *, ignore_files: bool = False) -> None:
    sa, sb = a.settings, b.settings
    if ignore_files:
        files = {f: None for f in ("imu_file", "gps_file", "aircraft_file", "tilt_file")}
        files.update(ktm_file=None, truth_file=None)
        sa, sb = dataclasses.replace(sa, **files), dataclasses.replace(sb, **files)
    assert sa == sb
    assert a.epoch == b.epoch
    assert a.tables().keys() == b.tables().keys()
    for name, df in a.tables().items():
        pd.testing.assert_frame_equal(df, b.tables()[name], check_exact=True, obj=name)


# --------------------------------------------------------------------------------------------
# round trips


@pytest.mark.parametrize("kind", ["increments", "rates"])
@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_round_trip_every_file_exact(tmp_path, kind, fmt):
    drop = make_drop(kind)
    out = write_drop(tmp_path / "d", drop, format=fmt)
    names = sorted(p.name for p in out.iterdir())
    expected = ["bus1553", "gps", "imu", "ktm", "tilt", "truth"]
    assert names == sorted(["drop.toml", *(f"{s}.{fmt}" for s in expected)])
    back = load_drop(out)
    assert back.path == out
    assert back.warnings == ()
    assert_same_drop(drop, back, ignore_files=fmt == "parquet")
    assert back.settings.imu_file == f"imu.{fmt}"


def test_time_precision_at_seconds_of_week(tmp_path):
    drop = make_drop()
    back = load_drop(write_drop(tmp_path / "d", drop))
    t_abs = back.to_absolute(back.imu["t"])
    assert t_abs.min() > 6.04e5
    # The absolute times in the file are the float64 values written, bit for bit ...
    np.testing.assert_array_equal(t_abs, drop.to_absolute(drop.imu["t"]))
    # ... and resolve every nanosecond of the synthetic clock.
    t_ns = T0_NS + np.arange(len(t_abs), dtype=np.int64) * 10_000_000
    np.testing.assert_array_equal(np.round((t_abs - EPOCH) * 1e9).astype(np.int64), t_ns)
    assert back.epoch == EPOCH == np.floor(t_abs[0])
    text = (tmp_path / "d" / "imu.csv").read_text().splitlines()
    assert text[1].startswith("604000.123456789,")
    # The 1e-9 s digit survives in the relative clock too.
    assert abs(back.imu["t"].iloc[0] - 0.123456789) < 2e-10


def test_toml_contents_are_absolute_and_contract_shaped(tmp_path):
    drop = make_drop()
    out = write_drop(tmp_path / "d", drop)
    raw = tomllib.loads((out / "drop.toml").read_text())
    assert raw["schema"] == "pdpas-drop/1"
    assert raw["time"] == {"first_motion": EPOCH + 10.25, "exit": EPOCH + 15.5, "impact": 604029.0}
    assert raw["stationary"] == {"start": EPOCH + 1.0, "end": EPOCH + 9.5}
    assert raw["imu"]["file"] == "imu.csv" and raw["imu"]["kind"] == "increments"
    assert raw["gps"] == {"file": "gps.csv", "lever_arm_m": [0.0, 0.0, -0.5]}
    assert raw["aircraft"] == {"file": "bus1553.csv", "antenna_to_load_station_m": [-8.0, 0.0, 3.0]}
    assert raw["truth"] == {"ktm": "ktm.csv", "truth": "truth.csv"}
    assert raw["origin"] == {"lat_deg": 32.84, "lon_deg": -114.39, "h_m": 65.0}


def test_minimal_drop_and_optional_tables_absent(tmp_path):
    full = make_drop()
    s = DropSettings(
        first_motion=10.25, origin=(32.84, -114.39, 65.0), imu_kind="increments", imu_rate_hz=100.0
    )
    drop = Drop(None, s, EPOCH, full.imu, full.gps)
    out = write_drop(tmp_path / "d", drop)
    raw = tomllib.loads((out / "drop.toml").read_text())
    assert set(raw) == {"schema", "time", "origin", "imu", "gps"}
    back = load_drop(out)
    assert back.bus1553 is None and back.tilt is None and back.ktm is None and back.truth is None
    assert back.settings == s
    assert back.settings.gps_lever_arm_m == (0.0, 0.0, 0.0)


def test_parquet_accepted_beside_named_csv(tmp_path):
    drop = make_drop()
    out = write_drop(tmp_path / "d", drop)
    gps = pd.read_csv(out / "gps.csv")
    gps.to_parquet(out / "gps.parquet", index=False)
    (out / "gps.csv").unlink()
    back = load_drop(out)
    pd.testing.assert_frame_equal(back.gps, drop.gps, check_exact=True)


def test_comment_lines_and_whitespace(tmp_path):
    drop = make_drop()
    out = write_drop(tmp_path / "d", drop)
    p = out / "imu.csv"
    text = p.read_text()
    p.write_text("# recorded by a test\n#   second comment\n\n" + text.replace(",", ", ", 7))
    back = load_drop(out)
    pd.testing.assert_frame_equal(back.imu, drop.imu, check_exact=True)


def test_tilt_by_key_and_by_presence(tmp_path):
    drop = make_drop()
    renamed = dataclasses.replace(
        drop, settings=dataclasses.replace(drop.settings, tilt_file="c.csv")
    )
    out = write_drop(tmp_path / "a", renamed)
    raw = tomllib.loads((out / "drop.toml").read_text())
    assert raw["aircraft"]["tilt"] == "c.csv" and (out / "c.csv").is_file()
    assert load_drop(out).settings.tilt_file == "c.csv"
    out = write_drop(tmp_path / "b", drop)  # default name: found by its presence, no key written
    assert "tilt" not in tomllib.loads((out / "drop.toml").read_text())["aircraft"]
    back = load_drop(out)
    pd.testing.assert_frame_equal(back.tilt, drop.tilt, check_exact=True)


def test_unknown_keys_and_extra_columns_kept(tmp_path):
    drop = make_drop()
    out = write_drop(tmp_path / "d", drop)
    p = out / "drop.toml"
    p.write_text(p.read_text() + '\n[notes]\nwho = "test"\n')
    gps = pd.read_csv(out / "gps.csv")
    gps["n_sats"] = 9
    gps.to_csv(out / "gps.csv", index=False)
    back = load_drop(out)
    assert back.settings.raw["notes"] == {"who": "test"}
    assert (back.gps["n_sats"] == 9).all()
    again = load_drop(write_drop(tmp_path / "e", back))
    assert again.settings.raw["notes"] == {"who": "test"}
    pd.testing.assert_frame_equal(again.gps, back.gps, check_exact=True)


def test_drop_helpers():
    drop = make_drop("rates")
    t, w, f = drop.imu_arrays()
    assert t.dtype == w.dtype == f.dtype == np.float64
    assert w.shape == f.shape == (len(drop.imu), 3)
    np.testing.assert_array_equal(w[:, 1], drop.imu["gy"])
    np.testing.assert_array_equal(f[:, 2], drop.imu["az"])
    assert drop.to_absolute(1.5) == EPOCH + 1.5
    assert drop.to_relative(EPOCH + 2.0) == 2.0
    absolute = drop.absolute_tables()
    np.testing.assert_array_equal(absolute["gps"]["t"], drop.gps["t"] + EPOCH)
    rebuilt = Drop.from_absolute(drop.settings.shifted(EPOCH), **absolute)
    assert rebuilt.epoch == EPOCH
    assert_same_drop(drop, rebuilt)


def test_drop_error_format_and_pickle():
    e = DropError("sigma must be > 0 (got 0.0)", file="gps.csv", column="pos_sigma_m", row=17)
    assert str(e) == "gps.csv, column 'pos_sigma_m', row 17: sigma must be > 0 (got 0.0)"
    assert isinstance(e, ValueError)
    e2 = pickle.loads(pickle.dumps(DropError("x\ny", file="drop.toml", column="imu.rate_hz")))
    assert (e2.file, e2.column, e2.row) == ("drop.toml", "imu.rate_hz", None)
    assert str(e2) == "drop.toml, key 'imu.rate_hz': x y"
    assert str(DropError("bad", file="imu.csv", row=3, line=5)) == "imu.csv, row 3 (line 5): bad"


# --------------------------------------------------------------------------------------------
# solutions


def _trajectory(n=50):
    rng = np.random.default_rng(1)
    cols = _io.TRAJECTORY_COLUMNS
    df = pd.DataFrame({c: rng.standard_normal(n) for c in cols})
    df["t"] = np.arange(n) * 0.01 + 0.123456789
    df["sigma_n"] = rng.random(n)
    return df[["sigma_n", *cols]]  # out of order on purpose


def test_write_solution(tmp_path):
    traj = _trajectory()
    summary = {
        "n": np.int64(3),
        "rms": np.float64(0.25),
        "vec": np.arange(3.0),
        "bad": float("nan"),
        "path": tmp_path,
        "pair": (1, 2),
    }
    geo = {"type": "FeatureCollection", "features": []}
    out = write_solution(tmp_path / "out", traj, summary, geojson=geo, epoch=EPOCH)
    assert sorted(p.name for p in out.iterdir()) == [
        "summary.json",
        "track.geojson",
        "trajectory.csv",
        "trajectory.parquet",
    ]
    csv = pd.read_csv(out / "trajectory.csv")
    assert list(csv.columns) == [*_io.TRAJECTORY_COLUMNS, "sigma_n"]
    np.testing.assert_array_equal(csv["t"], traj["t"] + EPOCH)
    np.testing.assert_array_equal(csv["qx"], traj["qx"])
    pd.testing.assert_frame_equal(
        pd.read_parquet(out / "trajectory.parquet"), csv, check_exact=True
    )
    js = json.loads((out / "summary.json").read_text())
    assert js == {"n": 3, "rms": 0.25, "vec": [0.0, 1.0, 2.0], "bad": None, "path": str(tmp_path),
                  "pair": [1, 2]}  # fmt: skip
    assert json.loads((out / "track.geojson").read_text()) == geo
    # Into an existing folder: files replaced, other files left alone.
    (out / "plot.png").write_bytes(b"png")
    write_solution(out, traj.iloc[:10], {"n": 1})
    assert len(pd.read_csv(out / "trajectory.csv")) == 10
    assert (out / "plot.png").read_bytes() == b"png"
    assert sorted(p.name for p in out.iterdir() if p.name.startswith("."))  == []  # fmt: skip


def test_write_solution_missing_column(tmp_path):
    with pytest.raises(DropError) as e:
        write_solution(tmp_path / "o", _trajectory().drop(columns="qw"), {})
    assert (e.value.file, e.value.column) == ("trajectory.csv", "qw")
    assert not (tmp_path / "o").exists()


# --------------------------------------------------------------------------------------------
# atomic writes


def _fail_on_call(monkeypatch, k):
    calls = []
    real = _io._write_table

    def flaky(df, p):
        calls.append(p)
        if len(calls) == k:
            p.write_text("partial")  # the failure happens mid-file
            raise OSError("disk full")
        real(df, p)

    monkeypatch.setattr(_io, "_write_table", flaky)


def _snapshot(folder):
    return {p.relative_to(folder): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_write_drop_failure_leaves_nothing(tmp_path, monkeypatch):
    _fail_on_call(monkeypatch, 3)
    with pytest.raises(OSError, match="disk full"):
        write_drop(tmp_path / "d", make_drop())
    assert list(tmp_path.iterdir()) == []


def test_write_drop_failure_keeps_existing_folder(tmp_path, monkeypatch):
    out = write_drop(tmp_path / "d", make_drop(seed=1))
    before = _snapshot(out)
    with pytest.raises(FileExistsError):
        write_drop(out, make_drop(seed=2))
    _fail_on_call(monkeypatch, 4)
    with pytest.raises(OSError, match="disk full"):
        write_drop(out, make_drop(seed=2), overwrite=True)
    assert _snapshot(out) == before
    assert [p.name for p in tmp_path.iterdir()] == ["d"]
    monkeypatch.undo()
    write_drop(out, make_drop(seed=2), overwrite=True)  # and a successful overwrite replaces it
    assert _snapshot(out) != before
    assert [p.name for p in tmp_path.iterdir()] == ["d"]
    assert_same_drop(load_drop(out), make_drop(seed=2))


def test_write_solution_failure_keeps_existing_files(tmp_path, monkeypatch):
    out = write_solution(tmp_path / "out", _trajectory(), {"run": 1})
    before = _snapshot(out)
    with pytest.raises(TypeError, match="not JSON-serialisable"):
        write_solution(out, _trajectory(20), {"run": object()})  # fails after the tables
    assert _snapshot(out) == before
    _fail_on_call(monkeypatch, 2)
    with pytest.raises(OSError):
        write_solution(out, _trajectory(20), {"run": 2})
    assert _snapshot(out) == before
    _fail_on_call(monkeypatch, 1)
    with pytest.raises(OSError):
        write_solution(tmp_path / "new", _trajectory(20), {"run": 2})
    assert sorted(os.listdir(tmp_path)) == ["out"]


# --------------------------------------------------------------------------------------------
# optional contract keys: kind, [target], [reference]


def reference_table(drop: Drop, hz: float = 50.0, seed: int = 3) -> pd.DataFrame:
    """Another system's solution (relative times), full-precision random values."""
    rng = np.random.default_rng(seed)
    t0, t1 = float(drop.imu["t"].iloc[0]), float(drop.imu["t"].iloc[-1])
    m = int((t1 - t0 - 1.0) * hz)
    tt = (EPOCH + (t0 + 0.3 + np.arange(m) / hz + 1e-7 * rng.random(m))) - EPOCH
    ref = pd.DataFrame({"t": tt})
    ref["lat_deg"] = 32.84 + 1e-3 * rng.standard_normal(m)
    ref["lon_deg"] = -114.39 + 1e-3 * rng.standard_normal(m)
    ref["h_m"] = 500.0 + rng.standard_normal(m)
    for c in ("vn", "ve", "vd"):
        ref[c] = rng.standard_normal(m)
    ref["roll_deg"] = rng.uniform(-30, 30, m)
    ref["pitch_deg"] = rng.uniform(-30, 30, m)
    ref["yaw_deg"] = rng.uniform(-180, 180, m)
    return ref


def flight_drop(**settings_kw) -> Drop:
    full = make_drop()
    s = DropSettings(
        kind="flight",
        origin=(32.84, -114.39, 65.0),
        imu_kind="increments",
        imu_rate_hz=100.0,
        reference_file="reference.csv",
        reference_source="PX4 EKF2",
        **settings_kw,
    )
    return Drop(None, s, EPOCH, full.imu, full.gps, reference=reference_table(full))


def test_flight_without_first_motion_starts_at_the_first_imu_sample(tmp_path):
    drop = flight_drop()
    assert drop.settings.first_motion == drop.imu["t"].iloc[0]  # resolved in memory
    out = write_drop(tmp_path / "d", drop)
    raw = tomllib.loads((out / "drop.toml").read_text())
    assert raw["kind"] == "flight"
    assert "time" not in raw  # not stated, so not written
    assert raw["reference"] == {"file": "reference.csv", "source": "PX4 EKF2"}
    back = load_drop(out)
    assert back.settings.kind == "flight"
    assert back.settings.first_motion == back.imu["t"].iloc[0] == drop.imu["t"].iloc[0]
    assert back.settings.reference_source == "PX4 EKF2"
    pd.testing.assert_frame_equal(back.reference, drop.reference, check_exact=True)
    assert "reference" in back.tables()


def test_flight_with_a_stated_first_motion_keeps_it(tmp_path):
    drop = flight_drop(first_motion=12.5)
    raw = tomllib.loads((write_drop(tmp_path / "d", drop) / "drop.toml").read_text())
    assert raw["time"] == {"first_motion": EPOCH + 12.5}
    assert load_drop(tmp_path / "d").settings.first_motion == 12.5


def test_drop_kind_default_not_written_and_reference_absent(tmp_path):
    drop = make_drop()
    out = write_drop(tmp_path / "d", drop)
    raw = tomllib.loads((out / "drop.toml").read_text())
    assert "kind" not in raw and "target" not in raw and "reference" not in raw
    back = load_drop(out)
    assert back.settings.kind == "drop"
    assert back.settings.target is None and back.reference is None


@pytest.mark.parametrize(
    "target",
    [
        TargetSettings(lat_deg=32.8412, lon_deg=-114.3921, radius_m=(25.0, 50.0, 100.0)),
        TargetSettings(lat_deg=32.8412, lon_deg=-114.3921, h_m=61.5),
        TargetSettings(crs="EPSG:32611", easting_m=712345.0, northing_m=3634567.25),
    ],
    ids=["geodetic-rings", "geodetic-h", "projected"],
)
def test_target_round_trip(tmp_path, target):
    drop = make_drop()
    drop = Drop(
        None, dataclasses.replace(drop.settings, target=target), drop.epoch, drop.imu, drop.gps
    )
    out = write_drop(tmp_path / "d", drop)
    raw = tomllib.loads((out / "drop.toml").read_text())
    assert raw["target"] == {
        k: (list(v) if isinstance(v, tuple) else v)
        for k, v in dataclasses.asdict(target).items()
        if v not in (None, ())
    }
    back = load_drop(out).settings.target
    assert back == target
    assert back.is_projected == (target.crs is not None)


def test_reference_round_trip_parquet(tmp_path):
    drop = flight_drop()
    back = load_drop(write_drop(tmp_path / "d", drop, format="parquet"))
    assert back.settings.reference_file == "reference.parquet"
    pd.testing.assert_frame_equal(back.reference, drop.reference, check_exact=True)


def test_imu_gaps_allowed_only_when_asked(tmp_path):
    drop = make_drop()
    imu = drop.imu.drop(index=range(500, 700)).reset_index(drop=True)  # a 2 s dropout
    gappy = Drop(None, drop.settings, drop.epoch, imu, drop.gps)
    with pytest.raises(DropError, match="IMU gap of 2.01 s"):
        write_drop(tmp_path / "a", gappy)
    out = write_drop(tmp_path / "b", gappy, allow_gaps=True)
    with pytest.raises(DropError, match="IMU gap"):
        load_drop(out)
    back = load_drop(out, allow_gaps=True)
    assert len(back.imu) == len(imu) and back.warnings == ()
    assert np.diff(back.imu["t"].to_numpy()).max() == pytest.approx(2.01, abs=1e-9)


def test_stated_imu_ranges_are_checked_at_load(tmp_path):
    out = write_drop(tmp_path / "d", make_drop())
    p = out / "drop.toml"
    text = p.read_text()
    p.write_text(text.replace("[imu]\n", "[imu]\ngyro_range_deg_s = 450.0\n", 1))
    assert load_drop(out).settings.raw["imu"]["gyro_range_deg_s"] == 450.0
    for bad in ("-5.0", "0", '"450"'):
        p.write_text(text.replace("[imu]\n", f"[imu]\naccel_range_g = {bad}\n", 1))
        with pytest.raises(DropError, match="accel_range_g") as e:
            load_drop(out)
        assert "drop.toml" in str(e.value)
