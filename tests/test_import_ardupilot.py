"""ArduPilot import from pymavlink's sample DataFlash log (read from ``shared/data``, never copied),
and fuzzed (truncated, corrupted, empty, foreign) logs ending in one clear line."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest
from _autopilot_data import need
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pdpas_jax._core.errors import DropError
from pdpas_jax._data.importers import import_ardupilot
from pdpas_jax._data.importers.ardupilot import read_dataflash
from pdpas_jax._data.io import load_drop
from pdpas_jax.app import main


@pytest.fixture(scope="module")
def bin_log():
    return need("autopilot-samples", "ardupilot-test.BIN")


@pytest.fixture(scope="module")
def imported(bin_log):
    return import_ardupilot(bin_log)


@pytest.fixture(scope="module")
def messages(bin_log):
    return read_dataflash(bin_log)[0]


def test_imu_rates_and_settings(imported, messages):
    drop, _ = imported
    s = drop.settings
    assert s.kind == "flight" and s.imu_kind == "rates"  # this log has no delta angles
    imu = messages["IMU"]
    assert len(drop.imu) == len(imu) == 45
    assert s.imu_rate_hz == pytest.approx(50.0, rel=0.01)
    assert drop.imu["gx"].iloc[0] == imu["GyrX"].iloc[0]
    assert drop.imu["az"].iloc[0] == imu["AccZ"].iloc[0] == pytest.approx(-9.781, abs=1e-3)
    assert drop.to_absolute(drop.imu["t"].iloc[0]) == imu["TimeUS"].iloc[0] / 1e6


def test_gps_with_gpa_accuracies(imported, messages):
    drop, found = imported
    gps, gpa = messages["GPS"], messages["GPA"]
    assert len(drop.gps) == 5
    g = drop.gps.iloc[0]
    assert g["lat_deg"] == gps["Lat"].iloc[0] and g["h_m"] == gps["Alt"].iloc[0]
    c = math.radians(gps["GCrs"].iloc[0])
    assert g["vn"] == pytest.approx(gps["Spd"].iloc[0] * math.cos(c))
    assert g["ve"] == pytest.approx(gps["Spd"].iloc[0] * math.sin(c))
    assert g["vd"] == gps["VZ"].iloc[0]
    assert g["pos_sigma_m"] == pytest.approx(gpa["HAcc"].iloc[0])
    assert g["vel_sigma_m_s"] == pytest.approx(gpa["SAcc"].iloc[0])
    assert g["pos_sigma_d_m"] == pytest.approx(gpa["VAcc"].iloc[0])
    assert drop.settings.origin == (g["lat_deg"], g["lon_deg"], g["h_m"])
    assert any("no GPA.Und" in w and "MSL" in w for w in found)


def test_logs_before_3_3_are_timed_by_timems_and_gps_t(imported, messages, monkeypatch):
    """Logs of ArduPilot before 3.3 (2015) stamp messages with TimeMS (ms), and GPS with T
    (boot ms; its TimeMS is the GPS time of week): the same log rewritten that way imports to
    the same samples and fixes, at the same times to the millisecond."""
    import pdpas_jax._data.importers.ardupilot as ap

    old = {}
    for name, df in messages.items():
        ms = (df["TimeUS"] // 1000).astype(np.int64)
        df = df.drop(columns=["TimeUS"])
        if name == "GPS":  # week milliseconds: nothing like the boot clock
            old[name] = df.assign(TimeMS=ms + 86_400_000, T=ms)
        elif name != "GPA":  # no GPA before 3.3
            old[name] = df.assign(TimeMS=ms)
    monkeypatch.setattr(ap, "read_dataflash", lambda p: (old, []))
    drop, found = import_ardupilot("old.bin")
    new, _ = imported
    assert len(drop.imu) == len(new.imu) and len(drop.gps) == len(new.gps)
    for a, b in ((drop.imu, new.imu), (drop.gps, new.gps)):
        t_old, t_new = drop.to_absolute(a["t"]), new.to_absolute(b["t"])
        np.testing.assert_allclose(t_old, t_new, atol=1e-3, rtol=0)
    np.testing.assert_array_equal(drop.imu["gx"], new.imu["gx"])
    assert any("no GPA messages" in w for w in found)
    no_time = {"IMU": old["IMU"].drop(columns=["TimeMS"]), "GPS": old["GPS"]}
    monkeypatch.setattr(ap, "read_dataflash", lambda p: (no_time, []))
    with pytest.raises(DropError, match="no TimeUS field") as e:
        import_ardupilot("old.bin")
    assert e.value.column == "TimeUS" and "IMU" in str(e.value)


def test_reference_from_the_ekf(imported, messages):
    drop, _ = imported
    ref = drop.reference
    nkf = messages["NKF1"]
    assert drop.settings.reference_source == "ArduPilot EKF2" and len(ref) == len(nkf) == 24
    assert ref["roll_deg"].iloc[0] == nkf["Roll"].iloc[0]
    assert ref["yaw_deg"].iloc[0] == pytest.approx(nkf["Yaw"].iloc[0] - 360.0)  # into +-180
    assert ref["vn"].iloc[3] == nkf["VN"].iloc[3]
    # PN/PE/PD about the EKF origin agree with the logged position POS to a few cm.
    pos = messages["POS"]
    t_pos = pos["TimeUS"].to_numpy() / 1e6
    t_ref = drop.to_absolute(ref["t"].to_numpy())
    lat = np.interp(t_ref, t_pos, pos["Lat"].to_numpy())
    alt = np.interp(t_ref, t_pos, pos["Alt"].to_numpy())
    inside = (t_ref > t_pos[0]) & (t_ref < t_pos[-1])
    assert np.abs(ref["lat_deg"].to_numpy() - lat)[inside].max() * 111_000 < 0.1
    assert np.abs(ref["h_m"].to_numpy() - alt)[inside].max() < 0.1


def test_clock_report_and_cli(bin_log, tmp_path, capsys):
    out = tmp_path / "apm"
    assert main(["import", "ardupilot", str(bin_log), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "ardupilot-test.BIN:IMU: 3 dropouts" in text  # intervals of 40-55 ms at 50 Hz
    assert "timing jitter" in text
    raw = tomllib.loads((out / "drop.toml").read_text())
    assert raw["kind"] == "flight" and raw["reference"]["source"] == "ArduPilot EKF2"
    clock = raw["source"]["clock"]["IMU"]
    assert len(clock["gaps"]) == 3 and clock["dt_max_s"] < 0.04
    back = load_drop(out, allow_gaps=True)
    assert back.reference is not None and len(back.gps) == 5


# --------------------------------------------------------------------------------------------
# hard inputs


def _clean(source, tmp_path):
    try:
        return import_ardupilot(source)[0]
    except DropError as e:
        assert "\n" not in str(e) and source.name in str(e), str(e)
        out = tmp_path / "out"
        assert main(["import", "ardupilot", str(source), "--out", str(out)]) == 2
        assert not out.exists() and not any(p.name.startswith(".out") for p in tmp_path.iterdir())
        return None


def test_empty_foreign_and_missing(tmp_path, capsys):
    empty = tmp_path / "empty.bin"
    empty.write_bytes(b"")
    assert _clean(empty, tmp_path) is None
    text = tmp_path / "notes.bin"
    text.write_text("this is not a log\n")
    assert _clean(text, tmp_path) is None
    err = capsys.readouterr().err
    assert "empty.bin: empty file" in err and "notes.bin: not a binary DataFlash log" in err
    assert "Traceback" not in err
    with pytest.raises(DropError, match="ArduPilot log not found"):
        import_ardupilot(tmp_path / "nope.bin")


@settings(
    max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    frac=st.floats(0.0, 0.999),
    seed=st.integers(0, 2**31 - 1),
    mode=st.sampled_from(["cut", "flip"]),
)
def test_fuzzed_bin_fails_cleanly_or_imports(bin_log, tmp_path_factory, frac, seed, mode):
    tmp = tmp_path_factory.mktemp("fz")
    data = bytearray(bin_log.read_bytes())
    if mode == "cut":
        data = data[: max(2, int(frac * len(data)))]
    else:
        rng = np.random.default_rng(seed)
        for i in rng.integers(2, len(data), 40):
            data[i] = int(rng.integers(0, 256))
    p = tmp / "bad.bin"
    p.write_bytes(bytes(data))
    drop = _clean(p, tmp)
    if drop is not None:
        assert drop.settings.kind == "flight" and len(drop.imu) >= 2 and len(drop.gps) >= 1
