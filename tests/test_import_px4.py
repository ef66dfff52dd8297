"""PX4 import: the real flight log 376 (ulog2csv CSV), pyulog's sample .ulg, a synthetic CSV folder
with the autopilot's own solution, clock problems, and fuzzed (truncated, corrupted, empty) inputs.

The logs are read from ``shared/data`` outside the repository (skipped when absent)."""

from __future__ import annotations

import math
import shutil
import tomllib

import numpy as np
import pandas as pd
import pytest
from _autopilot_data import need
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pdpas_jax._core.errors import DropError
from pdpas_jax._data.importers import import_px4, write_imported
from pdpas_jax._data.importers.logs import quat_to_euler_deg
from pdpas_jax._data.io import load_drop
from pdpas_jax.app import main

PREFIX = "log_376_2018-11-1-10-18-58"


@pytest.fixture(scope="module")
def log376():
    return need("px4-log376")


@pytest.fixture(scope="module")
def imported376(log376):
    return import_px4(log376)


@pytest.fixture(scope="module")
def ulg():
    return need("autopilot-samples", "px4-sample_log_small.ulg")


# --------------------------------------------------------------------------------------------
# the real log


def test_log376_maps_increments_gps_and_settings(log376, imported376):
    drop, _ = imported376
    s = drop.settings
    assert s.kind == "flight" and s.imu_kind == "increments" and s.imu_rate_hz == 250.0
    assert s.aircraft_file is None and drop.reference is None  # no EKF topics in these CSVs
    raw = pd.read_csv(log376 / f"{PREFIX}_sensor_combined_0.csv")
    assert len(drop.imu) == len(raw) == 37989
    k = 1000
    want = raw["gyro_rad[2]"].iloc[k] * raw["gyro_integral_dt"].iloc[k] * 1e-6
    assert drop.imu["dthz"].iloc[k] == pytest.approx(want, rel=1e-14)
    want = raw["accelerometer_m_s2[2]"].iloc[k] * raw["accelerometer_integral_dt"].iloc[k] * 1e-6
    assert drop.imu["dvz"].iloc[k] == pytest.approx(want, rel=1e-14)
    assert drop.to_absolute(drop.imu["t"].iloc[k]) == pytest.approx(raw["timestamp"].iloc[k] / 1e6)
    gps = pd.read_csv(log376 / f"{PREFIX}_vehicle_gps_position_0.csv")
    assert len(drop.gps) == 760  # every row is fix_type 4 (DGPS)
    g = drop.gps.iloc[0]
    assert s.origin == (g["lat_deg"], g["lon_deg"], g["h_m"])  # the first good fix
    assert g["lat_deg"] == gps["lat"].iloc[0] * 1e-7
    assert g["h_m"] == gps["alt_ellipsoid"].iloc[0] * 1e-3
    assert g["pos_sigma_m"] == pytest.approx(gps["eph"].iloc[0])
    assert g["vel_sigma_m_s"] == pytest.approx(gps["s_variance_m_s"].iloc[0])
    assert drop.gps["vd"].iloc[5] == pytest.approx(gps["vel_d_m_s"].iloc[5])


def test_log376_reports_the_dropouts_and_keeps_them_as_gaps(imported376):
    drop, found = imported376
    clock = drop.settings.raw["source"]["clock"]["sensor_combined"]
    t0 = drop.to_absolute(drop.imu["t"].iloc[0])
    gaps = [(a - t0, b - a) for a, b in clock["gaps"]]
    long_ = [(round(a, 2), round(d, 2)) for a, d in gaps if d > 0.1]
    # The 2.24 s dropout at ~46 s and ~3 s in pieces at 122-125 s (README), nothing filled.
    assert (46.36, 2.24) in long_
    pieces = sum(d for a, d in gaps if 121.5 < a < 125.5)
    assert 3.0 < pieces < 3.3
    assert len(gaps) == 12 and clock["rate_hz"] == 250.0
    assert np.diff(drop.imu["t"].to_numpy()).max() == pytest.approx(2.2416, abs=1e-4)
    lines = [w for w in found if "sensor_combined_0.csv" in w and "dropouts (" in w]
    assert len(lines) == 1 and "2.242 s at 46.364..48.606 s" in lines[0]
    gps_lines = [w for w in found if "vehicle_gps_position_0.csv" in w and "dropouts (" in w]
    assert "2.797 s at 45.879" in gps_lines[0] and "3.608 s at 121.878" in gps_lines[0]
    # Jitter statistics of the IMU clock (outside the dropouts): 4 ms +- ~0.07 ms.
    assert clock["dt_median_s"] == pytest.approx(0.004, abs=1e-9)
    assert 2e-5 < clock["dt_std_s"] < 2e-4
    assert any("timing jitter" in w and "sensor_combined" in w for w in found)
    # The increment after a dropout covers only its own integral_dt: reported.
    assert any("integral_dt differs from the timestamp step" in w for w in found)


def test_log376_cli_writes_a_flight_folder(log376, tmp_path, capsys):
    out = tmp_path / "px4"
    assert main(["import", "px4", str(log376), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "2.242 s at 46.364" in text and "37989 IMU samples" in text
    raw = tomllib.loads((out / "drop.toml").read_text())
    assert raw["kind"] == "flight" and "time" not in raw and "aircraft" not in raw
    assert raw["imu"]["rate_hz"] == 250.0
    with pytest.raises(DropError, match="IMU gap of 2.24") as e:
        load_drop(out, repair=True)  # the gap is kept as a gap: the loader does not fill 2.24 s
    assert e.value.file == "imu.csv"
    back = load_drop(out, allow_gaps=True)
    assert back.settings.first_motion == back.imu["t"].iloc[0]
    assert len(back.imu) == 37989 and "gyro_integral_dt_s" in back.imu.columns


# --------------------------------------------------------------------------------------------
# the sample .ulg


def test_sample_ulg(ulg):
    drop, found = import_px4(ulg)
    s = drop.settings
    assert s.imu_kind == "increments" and len(drop.imu) == 1298
    assert s.imu_rate_hz == pytest.approx(1e6 / 4888, rel=1e-3)
    assert len(drop.gps) == 32
    assert s.origin.lat_deg == pytest.approx(63.4170622) and s.origin.h_m == pytest.approx(106.766)
    # vehicle_local_position is logged, but never with a global reference: no [reference].
    assert drop.reference is None
    assert any("no row with a valid global position" in w for w in found)
    assert any("0.161 s at 0.000..0.161 s" in w for w in found)  # the first interval: a dropout


# --------------------------------------------------------------------------------------------
# a synthetic ulog2csv folder: reference, rates, clock problems


def _quat(roll, pitch, yaw):
    """q_nb for 3-2-1 Euler angles (rad), scalar first."""
    cr, sr, cp, sp = (
        math.cos(roll / 2),
        math.sin(roll / 2),
        math.cos(pitch / 2),
        math.sin(pitch / 2),
    )
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]


def synthetic_folder(
    root, *, integral=True, shuffle=False, rate_step=False, reference=True, gps_layout="old",
    gps_topic="vehicle_gps_position",
):  # fmt: skip
    root.mkdir()
    n = 2000
    dt_us = np.full(n, 4000)
    if rate_step:
        dt_us[1000:] = 8000  # 250 Hz -> 125 Hz halfway
    ts = 10_000_000 + np.cumsum(dt_us)
    sc = pd.DataFrame({"timestamp": ts})
    for k in range(3):
        sc[f"gyro_rad[{k}]"] = 0.01 * (k + 1)
    if integral:
        sc["gyro_integral_dt"] = dt_us
    sc["accelerometer_timestamp_relative"] = 0
    sc["accelerometer_m_s2[0]"] = 0.1
    sc["accelerometer_m_s2[1]"] = -0.2
    sc["accelerometer_m_s2[2]"] = -9.8
    if integral:
        sc["accelerometer_integral_dt"] = dt_us
    if shuffle:
        sc.iloc[[500, 501]] = sc.iloc[[501, 500]].to_numpy()  # two rows logged out of order
    sc.to_csv(root / "log_1_sensor_combined_0.csv", index=False)
    tg = ts[0] + np.arange(0, int((ts[-1] - ts[0]) / 200_000)) * 200_000
    m = len(tg)
    gps = pd.DataFrame(
        {
            "timestamp": tg,
            "lat": np.full(m, 473977420) + np.arange(m),
            "lon": np.full(m, 85455940),
            "alt": np.full(m, 488000),
            "alt_ellipsoid": np.full(m, 535000),
            "eph": 0.8,
            "epv": 1.5,
            "s_variance_m_s": 0.3,
            "vel_n_m_s": 0.1,
            "vel_e_m_s": 0.0,
            "vel_d_m_s": 0.0,
            "fix_type": np.where(np.arange(m) < 3, 2, 3),  # the first three: 2-D only
            "vel_ned_valid": 1,
        }
    )
    if gps_layout == "new":  # PX4 >= 1.14: float64 degrees and metres, other names
        gps = gps.assign(
            latitude_deg=gps["lat"] * 1e-7,
            longitude_deg=gps["lon"] * 1e-7,
            altitude_msl_m=gps["alt"] * 1e-3,
            altitude_ellipsoid_m=gps["alt_ellipsoid"] * 1e-3,
        ).drop(columns=["lat", "lon", "alt", "alt_ellipsoid"])
    gps.to_csv(root / f"log_1_{gps_topic}_0.csv", index=False)
    if reference:
        ta = ts[::10]
        q = np.array(
            [_quat(0.1, -0.2, math.radians(170.0 + 20.0 * k / len(ta))) for k in range(len(ta))]
        )
        att = pd.DataFrame({"timestamp": ta, **{f"q[{k}]": q[:, k] for k in range(4)}})
        att.to_csv(root / "log_1_vehicle_attitude_0.csv", index=False)
        tl = ts[5::20]
        loc = pd.DataFrame(
            {
                "timestamp": tl,
                "ref_lat": 47.397742,
                "ref_lon": 8.545594,
                "ref_alt": 488.0,
                "x": 100.0,
                "y": -50.0,
                "z": -10.0,
                "vx": 1.0,
                "vy": 2.0,
                "vz": -0.5,
                "xy_valid": np.where(np.arange(len(tl)) < 4, 0, 1),
                "z_valid": 1,
                "v_xy_valid": 1,
                "v_z_valid": 1,
                "xy_global": 1,
            }
        )
        loc.to_csv(root / "log_1_vehicle_local_position_0.csv", index=False)
    return root


def test_synthetic_reference_from_local_position_and_attitude(tmp_path):
    drop, found = import_px4(synthetic_folder(tmp_path / "s"))
    ref = drop.reference
    assert drop.settings.reference_source == "PX4 EKF2"
    assert len(ref) == 100 - 4  # rows before xy_valid are left out
    # x = 100 m north, y = -50 m east of the reference point; MSL + geoid height (47 m).
    assert ref["lat_deg"].iloc[0] == pytest.approx(47.397742 + 100.0 / 111_200.0, abs=2e-6)
    assert ref["lon_deg"].iloc[0] == pytest.approx(8.545594 - 50.0 / 75_300.0, abs=2e-6)
    assert ref["h_m"].iloc[0] == pytest.approx(488.0 + 10.0 + 47.0)
    assert (ref["vn"] == 1.0).all() and (ref["vd"] == -0.5).all()
    assert ref["roll_deg"].iloc[0] == pytest.approx(math.degrees(0.1), abs=1e-6)
    assert ref["pitch_deg"].iloc[0] == pytest.approx(math.degrees(-0.2), abs=1e-6)
    yaw = ref["yaw_deg"].to_numpy()
    assert yaw.min() < -170.0 and yaw.max() > 170.0  # across +-180, interpolated without a jump
    assert np.abs(np.diff(np.unwrap(np.radians(yaw)))).max() < math.radians(1.0)
    assert any("3 rows without a 3-D fix" in w for w in found)
    assert drop.settings.origin.lat_deg == pytest.approx((473977420 + 3) * 1e-7)


@pytest.mark.parametrize("topic", ["vehicle_gps_position", "sensor_gps"])
def test_px4_1_14_gps_layout_gives_the_same_fixes(tmp_path, topic):
    """PX4 1.14 renamed the GPS message's position fields and changed their units
    (latitude_deg / longitude_deg in deg, altitude_*_m in m); a log of it, or one with only the
    receiver's sensor_gps, imports to the same fixes as the old layout."""
    old, _ = import_px4(synthetic_folder(tmp_path / "old", reference=False))
    new, found = import_px4(
        synthetic_folder(tmp_path / "new", reference=False, gps_layout="new", gps_topic=topic)
    )
    cols = ["t", "lat_deg", "lon_deg", "h_m", "vn", "ve", "vd", "pos_sigma_m", "vel_sigma_m_s"]
    np.testing.assert_allclose(new.gps[cols].to_numpy(), old.gps[cols].to_numpy(), rtol=0,
                               atol=1e-9)  # fmt: skip
    assert new.gps["h_m"].iloc[0] == pytest.approx(535.0)  # ellipsoidal, not MSL (488 m)
    notes = new.settings.raw["source"]["notes"]
    assert "gps_layout: deg, m (PX4 >= 1.14)" in notes
    assert "geoid_height_m: 47.0" in notes
    assert any("sensor_gps messages" in w for w in found) == (topic == "sensor_gps")


def test_gps_without_position_fields_names_the_missing_one(tmp_path):
    root = synthetic_folder(tmp_path / "s", reference=False)
    p = root / "log_1_vehicle_gps_position_0.csv"
    pd.read_csv(p).drop(columns=["lon"]).to_csv(p, index=False)
    with pytest.raises(DropError, match="missing field") as e:
        import_px4(root)
    assert e.value.column == "lon" and "vehicle_gps_position" in str(e.value)


def test_synthetic_written_and_loaded_with_reference(tmp_path):
    drop, _ = import_px4(synthetic_folder(tmp_path / "s"))
    out = write_imported(tmp_path / "d", drop, allow_gaps=True)
    raw = tomllib.loads((out / "drop.toml").read_text())
    assert raw["reference"] == {"file": "reference.csv", "source": "PX4 EKF2"}
    back = load_drop(out)
    pd.testing.assert_frame_equal(back.reference, drop.reference, check_exact=True)


def test_rates_without_integral_and_non_monotonic_and_rate_change(tmp_path):
    drop, found = import_px4(
        synthetic_folder(
            tmp_path / "s", integral=False, shuffle=True, rate_step=True, reference=False
        )
    )
    assert drop.settings.imu_kind == "rates" and drop.imu["gx"].iloc[0] == 0.01
    assert len(drop.imu) == 1999  # one of the two swapped rows is removed
    bad = [w for w in found if "non-monotonic" in w]
    assert len(bad) == 1 and "row 501 (t=12.008)" in bad[0]  # the stamp ahead of both neighbours
    change = [w for w in found if "sample rate changes" in w]
    assert len(change) == 1 and "125 Hz" in change[0]
    assert drop.settings.raw["source"]["notes"][-1].startswith("reference: not logged")


def test_quaternion_to_euler():
    rpy = quat_to_euler_deg(np.array([_quat(0.3, -0.4, 2.5), [1.0, 0.0, 0.0, 0.0]]))
    np.testing.assert_allclose(rpy[0], np.degrees([0.3, -0.4, 2.5]), atol=1e-9)
    np.testing.assert_allclose(rpy[1], 0.0, atol=1e-12)


# --------------------------------------------------------------------------------------------
# hard inputs: one DropError naming the file, CLI exit 2, no output folder


def _expect_clean_failure_or_success(source, tmp_path, name_in_error):
    try:
        drop, _ = import_px4(source)
    except DropError as e:
        text = str(e)
        assert "\n" not in text and name_in_error in text, text
        out = tmp_path / "out"
        assert main(["import", "px4", str(source), "--out", str(out)]) == 2
        assert not out.exists() and not any(p.name.startswith(".out") for p in tmp_path.iterdir())
        return None
    return drop


def test_empty_and_foreign_ulg(tmp_path, capsys):
    empty = tmp_path / "empty.ulg"
    empty.write_bytes(b"")
    assert _expect_clean_failure_or_success(empty, tmp_path, "empty.ulg") is None
    foreign = tmp_path / "photo.ulg"
    foreign.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(200))
    assert _expect_clean_failure_or_success(foreign, tmp_path, "photo.ulg") is None
    err = capsys.readouterr().err
    assert "photo.ulg: not a ULog file" in err and "Traceback" not in err


def test_empty_folder_and_empty_csv(tmp_path):
    (tmp_path / "none").mkdir()
    with pytest.raises(DropError, match="no sensor_combined topic"):
        import_px4(tmp_path / "none")
    src = synthetic_folder(tmp_path / "s", reference=False)
    (src / "log_1_vehicle_gps_position_0.csv").write_text("")
    with pytest.raises(DropError, match="log_1_vehicle_gps_position_0.csv: empty file"):
        import_px4(src)


@settings(
    max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    frac=st.floats(0.0, 0.999),
    seed=st.integers(0, 2**31 - 1),
    mode=st.sampled_from(["cut", "flip"]),
)
def test_fuzzed_ulg_fails_cleanly_or_imports(ulg, tmp_path_factory, frac, seed, mode):
    tmp = tmp_path_factory.mktemp("fz")
    data = bytearray(ulg.read_bytes())
    if mode == "cut":
        data = data[: int(frac * len(data))]
    else:
        rng = np.random.default_rng(seed)
        for i in rng.integers(0, len(data), 40):
            data[i] = int(rng.integers(0, 256))
    p = tmp / "bad.ulg"
    p.write_bytes(bytes(data))
    drop = _expect_clean_failure_or_success(p, tmp, "bad.ulg")
    if drop is not None:  # what was read must be a valid flight
        out = write_imported(tmp / "ok", drop, allow_gaps=True)
        assert load_drop(out, allow_gaps=True).settings.kind == "flight"


@settings(
    max_examples=10, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    which=st.sampled_from(["sensor_combined", "vehicle_gps_position", "vehicle_attitude"]),
    frac=st.floats(0.0, 1.0),
    junk=st.sampled_from([b"", b"\xff\xfe\x00", b"1,2,x,,\n", b"nan,nan\n", b'"\n']),
)
def test_fuzzed_csv_folder_fails_cleanly_or_imports(tmp_path_factory, which, frac, junk):
    tmp = tmp_path_factory.mktemp("fzc")
    src = synthetic_folder(tmp / "s")
    p = src / f"log_1_{which}_0.csv"
    data = p.read_bytes()
    p.write_bytes(data[: int(frac * len(data))] + junk)
    _expect_clean_failure_or_success(src, tmp, p.name)


def test_truncated_last_row_names_file_and_row(tmp_path):
    src = synthetic_folder(tmp_path / "s", reference=False)
    p = src / "log_1_sensor_combined_0.csv"
    text = p.read_text().rstrip("\n")
    p.write_text(text[: text.rfind(",")])  # the last row loses its last field
    with pytest.raises(DropError) as e:
        import_px4(src)
    assert e.value.file == p.name and e.value.row == 2000, str(e.value)


def test_missing_log_is_an_error(tmp_path):
    with pytest.raises(DropError, match="PX4 log not found"):
        import_px4(tmp_path / "nope.ulg")


def test_two_logs_in_one_folder(tmp_path, log376):
    src = synthetic_folder(tmp_path / "s", reference=False)
    shutil.copy(log376 / f"{PREFIX}_vehicle_air_data_0.csv", src)  # not read: not a topic used
    shutil.copy(src / "log_1_sensor_combined_0.csv", src / "log_2_sensor_combined_0.csv")
    with pytest.raises(DropError, match="several logs"):
        import_px4(src)
