"""Flight-log readers against one known flight written in every format (tests/logfactory.py).

The flight: straight, a 90 deg coordinated right turn at 35 m/s with bank up to
25 deg starting on heading 300 deg (so the heading crosses north), straight.
"""

from __future__ import annotations

import dataclasses
import math
import re
import sys
from pathlib import Path

import numpy as np
import pytest

from tests import logfactory as lf
from tests import logfactory_oldfw as oldfw
from tuning.logs import SUPPORTED_FORMATS, read_log, read_logs, sniff_format, write_heliturn_csv
from tuning.logs.common import euler_rates_to_body, geodetic_to_ned, quaternion_to_euler, wrap_pi
from tuning.logs.dataflash import MessageClock, read_tables
from tuning.record import FlightRecord, LogFormatError

FLIGHT = lf.synthetic_flight()


def _pyulog_imports() -> bool:
    try:
        import pyulog  # noqa: F401
    except ImportError:
        return False
    return True


# PX4 ULog needs the optional 'ulog' extra (pyulog): without it those cases skip (test_ulog_without_pyulog
# checks the error a user then gets).
NEEDS_PYULOG = pytest.mark.skipif(not _pyulog_imports(),
                                  reason="pyulog is not installed (pip install 'heliturn[ulog]')")
ULG = pytest.param("ulg", marks=NEEDS_PYULOG)


@pytest.fixture(scope="module")
def logdir(tmp_path_factory):
    return tmp_path_factory.mktemp("logs")


@pytest.fixture(scope="module")
def logs(logdir):
    """One file (or CSV directory) per format, written once for the module."""
    f = FLIGHT
    out = {
        "tlog": lf.write_tlog(logdir / "telemetry.tlog", f),
        "tlog-hil": lf.write_tlog(logdir / "sim.tlog", f, kind="hil"),
        "bin": lf.write_dataflash(logdir / "modern.bin", f),
        "log": lf.write_dataflash(logdir / "modern.log", f, text=True),
        "bin-old": lf.write_dataflash(logdir / "old.bin", f, variant="old"),
        "log-old": lf.write_dataflash(logdir / "old.log", f, variant="old", text=True),
        "ulg": lf.write_ulog(logdir / "px4.ulg", f),
        "heliturn-csv": lf.write_heliturn(logdir / "flight.csv", f),
    }
    try:
        csv_paths = lf.write_mavlogdump_csvs(out["bin"], logdir / "csv")
    except FileNotFoundError:
        csv_paths = []
    out["csv-dir"] = logdir / "csv" if csv_paths else None
    out["csv-files"] = csv_paths
    return out


def heading_change_deg(rec: FlightRecord) -> float:
    return math.degrees(rec.psi[-1] - rec.psi[0])


def truth_at(rec: FlightRecord, name: str, offset_s: float) -> np.ndarray:
    return np.interp(rec.t + offset_s, FLIGHT.t, getattr(FLIGHT, name))


# ---------------------------------------------------------------------------- known answers


def test_tlog_round_trip_within_integer_resolution(logs):
    rec = read_log(logs["tlog"])
    assert rec.format == "tlog"
    # The vehicle clock starts at 5 s boot time in the generator.
    offset = rec.meta["t0_log_s"] - 5.0
    assert abs(offset) < 1e-9
    np.testing.assert_allclose(rec.t, FLIGHT.t[::5][: rec.t.size], atol=1e-9)
    # lat/lon in 1e-7 deg (~1.1 cm), alt in mm, velocity in cm/s, angles float32.
    for name, tol in (("x", 0.012), ("y", 0.012), ("z", 0.0006), ("vn", 0.0051), ("ve", 0.0051),
                      ("vd", 0.0051), ("phi", 1e-6), ("theta", 1e-6), ("psi", 1e-6), ("p", 1e-6),
                      ("q", 1e-6), ("r", 1e-6)):
        err = np.max(np.abs(getattr(rec, name) - truth_at(rec, name, offset)))
        assert err < tol, f"{name}: max error {err}"
    np.testing.assert_allclose(rec.airspeed, 35.0, atol=1e-5)
    assert rec.meta["origin_lat_deg"] == pytest.approx(lf.ORIGIN[0])


def test_tlog_from_simulator_hil_messages(logs):
    rec = read_log(logs["tlog-hil"])
    assert "attitude from HIL_STATE_QUATERNION" in rec.notes
    for name, tol in (("x", 0.012), ("y", 0.012), ("phi", 1e-5), ("psi", 1e-5), ("r", 1e-6)):
        err = np.max(np.abs(getattr(rec, name) - truth_at(rec, name, rec.meta["t0_log_s"] - 5.0)))
        assert err < tol, f"{name}: max error {err}"


@pytest.mark.parametrize("key", ["tlog", "tlog-hil", "bin", "log", "bin-old", "log-old", ULG,
                                 "heliturn-csv", "csv-dir", "csv-files"])
def test_every_reader_recovers_turn(logs, key):
    src = logs[key]
    if not src:
        pytest.skip("mavlogdump.py not installed")
    rec = read_log(src)
    assert len(rec) > 100
    assert heading_change_deg(rec) == pytest.approx(90.0, abs=0.5)
    assert math.degrees(rec.phi.max()) == pytest.approx(25.0, abs=0.3)
    assert np.median(rec.ground_speed) == pytest.approx(35.0, abs=0.1)
    assert math.degrees(rec.psi[0]) % 360 == pytest.approx(300.0, abs=0.5)
    assert np.all(np.abs(np.diff(rec.psi)) < 0.1), "heading must be unwrapped"
    # yaw rate in the turn: g tan(25 deg)/35 m/s cos(25 deg) for r
    r_turn = 9.80665 * math.tan(math.radians(25)) / 35.0 * math.cos(math.radians(25))
    assert rec.r.max() == pytest.approx(r_turn, rel=0.02)
    assert abs(rec.x[0]) < 2.0 and abs(rec.y[0]) < 2.0
    assert np.all(np.diff(rec.t) > 0) and rec.t[0] == 0.0


def test_ekf_attitude_preferred_over_raw(logdir):
    biased = lf.write_dataflash(logdir / "biased.bin", FLIGHT, att_roll_offset_deg=3.0)
    rec = read_log(biased)
    assert math.degrees(rec.phi.max()) == pytest.approx(25.0, abs=0.05)
    assert any(n.startswith("attitude from XKF1 (EKF)") and "ATT" in n for n in rec.notes)
    raw_only = lf.write_dataflash(logdir / "raw.bin", FLIGHT, att_roll_offset_deg=3.0, ekf=False)
    rec = read_log(raw_only)
    assert math.degrees(rec.phi.max()) == pytest.approx(28.0, abs=0.05)
    assert "attitude from ATT (raw)" in rec.notes
    assert "velocity from GPS Spd/GCrs" in rec.notes


def test_old_firmware_without_ekf_derives_velocity(logdir):
    path = lf.write_dataflash(logdir / "old_noekf.log", FLIGHT, variant="old", text=True, ekf=False)
    rec = read_log(path)
    assert "position from GPS" in rec.notes
    assert "GPS has no Alt; used RelAlt" not in rec.notes  # old GPS still has Alt
    assert "velocity derived from GPS positions" in rec.notes
    assert "body rates derived from ATT attitude (Euler kinematics)" in rec.notes
    assert np.median(rec.ground_speed) == pytest.approx(35.0, abs=0.1)
    assert heading_change_deg(rec) == pytest.approx(90.0, abs=0.5)


def test_gps_relalt_only(logdir):
    """ArduCopter 3.x GPS with RelAlt and no Alt: use RelAlt, say so."""
    path = lf.write_dataflash(logdir / "relalt.log", FLIGHT, variant="old", text=True, ekf=False)
    text = path.read_text().replace("RelAlt,Alt", "RelAlt,Xlt")
    path.write_text(text)
    rec = read_log(path)
    assert "GPS has no Alt; used RelAlt" in rec.notes
    assert np.max(np.abs(rec.z)) < 0.01


def test_mavlogdump_csv_of_tlog(logs, logdir):
    out = lf.write_mavlogdump_csvs(logs["tlog"], logdir / "tlogcsv",
                                   types=("ATTITUDE,GLOBAL_POSITION_INT,VFR_HUD",))
    if not out:
        pytest.skip("mavlogdump.py not installed")
    rec = read_log(out[0])
    assert rec.format == "mavlogdump-csv"
    assert heading_change_deg(rec) == pytest.approx(90.0, abs=0.5)
    assert rec.airspeed is not None and np.median(rec.airspeed) == pytest.approx(35.0)


@NEEDS_PYULOG
def test_uniform_resampling_and_read_logs(logs):
    rec = read_log(logs["bin"], rate_hz=20.0)
    np.testing.assert_allclose(np.diff(rec.t), 0.05, atol=1e-9)
    recs = read_logs([logs["tlog"], logs["ulg"]])
    assert [r.format for r in recs] == ["tlog", "ulog"]


def test_heliturn_csv_round_trip(logs, tmp_path):
    rec = read_log(logs["bin"])
    path = write_heliturn_csv(rec, tmp_path / "rt.csv")
    back = read_log(path)
    for name in ("t", "x", "y", "z", "vn", "phi", "psi", "p", "r"):
        np.testing.assert_allclose(getattr(back, name), getattr(rec, name), atol=1e-9)
    assert back.format == "heliturn-csv"


def test_content_wins_over_extension(logs, tmp_path):
    wrong = tmp_path / "really_a_tlog.bin"
    wrong.write_bytes(logs["tlog"].read_bytes())
    rec = read_log(wrong)
    assert rec.format == "tlog"
    assert any("content is tlog" in n for n in rec.notes)
    assert sniff_format(logs["ulg"].read_bytes()[:64]) == "ulog"
    assert set(SUPPORTED_FORMATS) >= {"tlog", "dataflash-bin", "dataflash-text", "mavlogdump-csv",
                                      "ulog", "heliturn-csv"}


def test_common_math_known_answers():
    x, y, z, origin = geodetic_to_ned(np.array([47.0, 47.001]), np.array([8.0, 8.001]),
                                      np.array([500.0, 490.0]))
    # WGS-84: one millidegree at 47 deg N is 111.171 m of latitude and 76.055 m of longitude
    # (a sphere of the equatorial radius gives 111.32 and 75.92: 0.13 % and 0.18 % off)
    assert x[1] == pytest.approx(111.171, abs=0.002)
    assert y[1] == pytest.approx(76.055, abs=0.002)
    assert z[1] == pytest.approx(10.0)
    c, s = math.cos(0.3), math.sin(0.3)
    phi, theta, psi = quaternion_to_euler(np.array([c]), np.array([0.0]), np.array([0.0]), np.array([s]))
    assert psi[0] == pytest.approx(0.6) and phi[0] == pytest.approx(0.0)
    # Level turn: psi_dot only -> r = psi_dot cos(phi), q = psi_dot sin(phi).
    p, q, r = euler_rates_to_body(np.array([0.5]), np.array([0.0]), np.array([0.0]),
                                  np.array([0.0]), np.array([0.2]))
    assert (p[0], q[0], r[0]) == pytest.approx((0.0, 0.2 * math.sin(0.5), 0.2 * math.cos(0.5)))


# ---------------------------------------------------------------------------- errors


def _truncate(src, dst, fraction):
    data = src.read_bytes()
    dst.write_bytes(data[: int(len(data) * fraction)])
    return dst


@pytest.mark.parametrize("ext", ["tlog", "bin", "log", "ulg", "csv"])
def test_empty_file(tmp_path, ext):
    path = tmp_path / f"empty.{ext}"
    path.write_bytes(b"")
    with pytest.raises(LogFormatError, match=re.escape(str(path)) + r": empty file"):
        read_log(path)


@pytest.mark.parametrize("key", ["tlog", "bin", "log", ULG])
def test_truncated_mid_packet(logs, tmp_path, key):
    src = logs[key]
    # Cut in the middle of a packet: half the file still makes a (shorter) record.
    half = _truncate(src, tmp_path / f"half{src.suffix}", 0.5 + 1e-4)
    rec = read_log(half)
    assert 30.0 < heading_change_deg(rec) < 60.0
    # A sliver is not enough: an error naming the file and what is missing.
    sliver = _truncate(src, tmp_path / f"sliver{src.suffix}", 0.004)
    with pytest.raises(LogFormatError, match=re.escape(str(sliver)) + r": (too few|no ).*"):
        read_log(sliver)


@pytest.mark.parametrize("key", ["tlog", "bin", "log", ULG])
def test_corrupt_bytes(logs, tmp_path, key):
    src = logs[key]
    data = bytearray(src.read_bytes())
    rng = np.random.default_rng(7)
    data[300:] = rng.integers(0, 256, len(data) - 300, dtype=np.uint8).tobytes()
    path = tmp_path / f"garbage{src.suffix}"
    path.write_bytes(bytes(data))
    with pytest.raises(LogFormatError, match=re.escape(str(path)) + r": (too few|no |not a readable)"):
        read_log(path)


def test_corrupt_middle_of_tlog_is_skipped(logs, tmp_path):
    data = bytearray(logs["tlog"].read_bytes())
    n = len(data)
    data[n // 3: n // 2] = np.random.default_rng(3).integers(0, 256, n // 2 - n // 3,
                                                            dtype=np.uint8).tobytes()
    path = tmp_path / "holed.tlog"
    path.write_bytes(bytes(data))
    rec = read_log(path)
    assert heading_change_deg(rec) == pytest.approx(90.0, abs=0.5)
    assert any(n.startswith("gap of") for n in rec.notes)


@pytest.mark.parametrize("ext, what", [("tlog", "MAVLink telemetry log"), ("bin", "DataFlash binary"),
                                       ("ulg", "PX4 ULog"), ("log", "DataFlash text")])
def test_png_renamed(tmp_path, ext, what):
    path = tmp_path / f"picture.{ext}"
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 8)
    with pytest.raises(LogFormatError, match=re.escape(str(path)) + f": not a.*{what}.*PNG image"):
        read_log(path)


def test_csv_with_wrong_columns_names_field(logs, tmp_path):
    if not logs["csv-files"]:
        pytest.skip("mavlogdump.py not installed")
    att = next(p for p in logs["csv-files"] if p.name == "ATT.csv")
    lines = att.read_text().splitlines()
    bad = tmp_path / "ATT.csv"
    bad.write_text("\n".join([lines[0].replace(",Yaw,", ",Yow,")] + lines[1:]) + "\n")
    with pytest.raises(LogFormatError, match=re.escape(str(bad)) + r": column Yaw missing"):
        read_log([bad] + [p for p in logs["csv-files"] if p.name == "GPS.csv"])
    other = tmp_path / "plain.csv"
    other.write_text("time,a,b\n0,1,2\n")
    with pytest.raises(LogFormatError, match=re.escape(str(other)) + r": not a CSV"):
        read_log(other)
    helicsv = tmp_path / "heli.csv"
    text = logs["heliturn-csv"].read_text().replace("psi_deg", "heading_deg")
    helicsv.write_text(text)
    with pytest.raises(LogFormatError, match=re.escape(str(helicsv)) + r": heliturn CSV column psi_deg missing"):
        read_log(helicsv)


def test_missing_position_or_attitude_named(tmp_path):
    path = lf.write_tlog(tmp_path / "nopos.tlog", FLIGHT, omit=("GLOBAL_POSITION_INT",))
    with pytest.raises(LogFormatError, match=re.escape(str(path)) + r": no position \(GLOBAL_POSITION_INT"):
        read_log(path)
    path = lf.write_tlog(tmp_path / "noatt.tlog", FLIGHT, omit=("ATTITUDE",))
    with pytest.raises(LogFormatError, match=re.escape(str(path)) + r": no attitude \(ATTITUDE"):
        read_log(path)
    path = lf.write_dataflash(tmp_path / "noatt.bin", FLIGHT, omit=("ATT", "XKF1"))
    with pytest.raises(LogFormatError, match=re.escape(str(path)) + r": no attitude \(XKF1"):
        read_log(path)
    path = lf.write_dataflash(tmp_path / "nopos.bin", FLIGHT, ekf=False, omit=("GPS", "POS"))
    with pytest.raises(LogFormatError, match=re.escape(str(path)) + r": no position \(POS"):
        read_log(path)


def test_nan_filled_fields(tmp_path):
    nan_roll = dataclasses.replace(FLIGHT, phi=np.full_like(FLIGHT.phi, np.nan))
    path = lf.write_tlog(tmp_path / "nanroll.tlog", nan_roll)
    with pytest.raises(LogFormatError, match=re.escape(str(path)) + r": ATTITUDE.phi is NaN-filled"):
        read_log(path)
    path = lf.write_dataflash(tmp_path / "nanroll.bin", nan_roll, ekf=False)
    with pytest.raises(LogFormatError, match=re.escape(str(path)) + r": ATT.phi is NaN-filled"):
        read_log(path)
    path = lf.write_heliturn(tmp_path / "nan.csv", dataclasses.replace(FLIGHT, vn=FLIGHT.vn * np.nan))
    with pytest.raises(LogFormatError, match=re.escape(str(path)) + r": heliturn-csv.vn is NaN-filled"):
        read_log(path)


def test_too_few_samples(tmp_path):
    short = lf.synthetic_flight(rate_hz=50.0)
    short = dataclasses.replace(short, **{k: getattr(short, k)[:10] for k in
                                          ("t", "x", "y", "z", "vn", "ve", "vd", "phi", "theta",
                                           "psi", "p", "q", "r", "airspeed", "lat_deg", "lon_deg",
                                           "alt_m")})
    path = lf.write_heliturn(tmp_path / "short.csv", dataclasses.replace(
        short, **{k: getattr(short, k)[:5] for k in ("t", "x", "y", "z", "vn", "ve", "vd", "phi",
                                                     "theta", "psi", "p", "q", "r", "airspeed",
                                                     "lat_deg", "lon_deg", "alt_m")}))
    with pytest.raises(LogFormatError, match=re.escape(str(path)) + r": too few samples \(5"):
        read_log(path)


def test_ulog_without_pyulog(logs, monkeypatch):
    monkeypatch.setitem(sys.modules, "pyulog", None)
    with pytest.raises(LogFormatError, match=r"px4\.ulg: .*pip install heliturn\[ulog\]"):
        read_log(logs["ulg"])


def test_several_non_csv_paths_rejected(logs):
    with pytest.raises(LogFormatError, match=re.escape(str(logs["tlog"])) + r": several paths"):
        read_log([logs["tlog"], logs["bin"]])


def test_duplicate_and_backward_timestamps_dropped():
    from tuning.logs.common import Stream, clean_stream

    s = Stream("ATT", np.array([0.0, 0.1, 0.1, 0.05, 0.2, np.nan, 0.3]),
               {"phi": np.array([0.0, 1.0, 9.0, 9.0, 2.0, 9.0, np.nan])})
    out = clean_stream("f.bin", s, ("phi",))
    np.testing.assert_array_equal(out.t, [0.0, 0.1, 0.2])
    np.testing.assert_array_equal(out.cols["phi"], [0.0, 1.0, 2.0])


# ---------------------------------------------------------------------------- old firmware
# ArduCopter 3.0.x / 3.1 text logs (tests/logfactory_oldfw.py): GPS time of week where a
# boot clock is expected, ATT without a time field.

OLDFW_ATT_DT_S = 0.1  # the writer's ATT interval: the largest error interpolation may make


@pytest.mark.parametrize("variant, imu, clock_note", [
    ("3.0", True, "times from GPS.Time (GPS time of week); no message has a boot time"),
    ("3.1", False, "GPS.TimeMS is GPS time of week; GPS times from GPS.T (boot time)"),
    ("3.1-noT", True, f"GPS.TimeMS is {oldfw.TOW0_S - oldfw.BOOT0_S:.0f} s off the boot clock "
                      "(GPS time of week): times interpolated between clocked messages"),
])
def test_old_firmware_text_log_timed_from_its_own_clocks(tmp_path, variant, imu, clock_note):
    path = oldfw.write_oldfw_log(tmp_path / f"copter{variant}.log", FLIGHT, variant, imu=imu)
    n_att = oldfw.count_rows(path, "ATT")
    rec = read_log(path)
    assert rec.format == "dataflash-text"
    # Every ATT row is kept (none dropped as a duplicate time), on a time base that
    # spans the flight: first to last ATT row, 0.0 .. (n_att - 1) * 0.1 s in truth.
    assert len(rec) == n_att
    assert np.all(np.diff(rec.t) > 0)
    assert rec.t[-1] == pytest.approx((n_att - 1) * OLDFW_ATT_DT_S, abs=OLDFW_ATT_DT_S)
    assert any(n.startswith(clock_note) for n in rec.notes), rec.notes
    assert (f"ATT has no time field: times interpolated between clocked messages ({n_att} samples)"
            in rec.notes)
    assert heading_change_deg(rec) == pytest.approx(90.0, abs=0.5)
    assert math.degrees(rec.phi.max()) == pytest.approx(25.0, abs=0.3)
    assert np.median(rec.ground_speed) == pytest.approx(35.0, abs=0.1)
    # Position and attitude on one clock: the turn starts where the track starts to bend.
    psi_track = np.arctan2(rec.ve, rec.vn)
    assert np.max(np.abs(wrap_pi(psi_track - rec.psi))) < math.radians(3.0)
    if imu:
        assert "body rates from IMU gyros" in rec.notes
        r_turn = 9.80665 * math.tan(math.radians(25)) / 35.0 * math.cos(math.radians(25))
        assert rec.r.max() == pytest.approx(r_turn, rel=0.02)


def test_old_firmware_week_rollover_keeps_gps_time_increasing(tmp_path):
    """The 3.0.x log starts 10 s before the end of a GPS week: Time drops from ~604800 s to 0."""
    path = oldfw.write_oldfw_log(tmp_path / "rollover.log", FLIGHT, "3.0")
    tow = [int(line.split(",")[2]) for line in path.read_text().splitlines()
           if line.startswith("GPS,")]
    assert min(np.diff(tow)) < 0, "the synthetic log must cross the rollover"
    rec = read_log(path)
    assert len(rec) == oldfw.count_rows(path, "ATT")
    assert rec.t[-1] > 30.0


@pytest.mark.parametrize("variant", ["3.0", "3.1", "3.1-noT"])
def test_unclocked_times_interpolated_in_file_order(tmp_path, variant):
    path = oldfw.write_oldfw_log(tmp_path / f"clock{variant}.log", FLIGHT, variant)
    tables = read_tables(str(path), text=True)
    notes: list[str] = []
    clock = MessageClock(str(path), tables, notes)
    att = tables["ATT"]
    t = clock.times("ATT", att)
    assert t.size == oldfw.count_rows(path, "ATT")
    assert np.all(np.isfinite(t)) and np.all(np.diff(t) > 0)
    # Truth: ATT row k is at k * 0.1 s; interpolation errs by less than one ATT interval.
    truth = np.arange(t.size) * OLDFW_ATT_DT_S
    err = (t - t[0]) - truth
    assert np.max(np.abs(err - np.median(err))) < OLDFW_ATT_DT_S
    assert notes[-1] == ("ATT has no time field: times interpolated between clocked messages "
                         f"({t.size} samples)")


def test_unclocked_message_with_no_clock_in_log_is_named(tmp_path):
    """A 3.0.x log without GPS rows has no clocked message: ATT cannot be timed."""
    path = oldfw.write_oldfw_log(tmp_path / "noclock.log", FLIGHT, "3.0", imu=False)
    text = "\n".join(line for line in path.read_text().splitlines() if not line.startswith("GPS,"))
    path.write_text(text + "\n")
    tables = read_tables(str(path), text=True)
    clock = MessageClock(str(path), tables, [])
    with pytest.raises(LogFormatError, match=re.escape(str(path)) + r": ATT has no time field"):
        clock.times("ATT", tables["ATT"])


# Real logs: third-party, read from ../shared/realdata when it is there (see its README).
REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"


def _real(rel: str) -> Path:
    path = REALDATA / rel
    if not path.exists():
        pytest.skip(f"{path} not present (real development logs are not part of the project)")
    return path


def _lines(path: Path) -> list[str]:
    return path.read_text(encoding="utf-8", errors="replace").splitlines()


def test_real_copter31_log_keeps_every_att_sample():
    path = _real("loganalyzer/mechanical_fail.log")
    lines = _lines(path)
    gps_t_ms = [float(line.split(",")[-1]) for line in lines if line.startswith("GPS,")]
    gps_rows = [k for k, line in enumerate(lines) if line.startswith("GPS,")]
    att_inside = sum(1 for k, line in enumerate(lines)
                     if line.startswith("ATT,") and gps_rows[0] < k < gps_rows[-1])
    rec = read_log(path)
    assert len(rec) == att_inside
    assert rec.t[-1] == pytest.approx((max(gps_t_ms) - min(gps_t_ms)) / 1e3, abs=0.5)
    assert "GPS.TimeMS is GPS time of week; GPS times from GPS.T (boot time)" in rec.notes
    assert any(n.startswith("ATT has no time field: times interpolated") for n in rec.notes)


def test_real_copter30_log_without_gps_week_is_read():
    path = _real("loganalyzer/robert_lefebvre_octo_PM.log")
    lines = _lines(path)
    gps = [(k, float(line.split(",")[2])) for k, line in enumerate(lines) if line.startswith("GPS,")]
    att_inside = sum(1 for k, line in enumerate(lines)
                     if line.startswith("ATT,") and gps[0][0] < k < gps[-1][0])
    rec = read_log(path)
    assert "times from GPS.Time (GPS time of week); no message has a boot time" in rec.notes
    assert len(rec) == att_inside
    assert rec.t[-1] == pytest.approx((gps[-1][1] - gps[0][1]) / 1e3, abs=0.5)


def test_real_copter30_log_without_gps_names_missing_position():
    path = _real("loganalyzer/underpowered.log")
    with pytest.raises(LogFormatError, match=re.escape(str(path)) + r": no position \(POS/.*GPS"):
        read_log(path)


def test_real_plane_bin_still_read_from_timeus():
    from pymavlink import DFReader

    path = _real("pymavlink/test.BIN")
    reader = DFReader.DFReader_binary(str(path))
    nkf1, pos = [], []
    while (m := reader.recv_match(type=["NKF1", "POS"])) is not None:
        (nkf1 if m.get_type() == "NKF1" else pos).append(m.TimeUS * 1e-6)
    rec = read_log(path)
    assert "attitude from NKF1 (EKF); also present, not used: ATT, AHR2" in rec.notes
    inside = [t for t in nkf1 if min(pos) <= t <= max(pos)]
    assert len(rec) == len(inside)
    assert rec.t[-1] == pytest.approx(max(inside) - min(inside), abs=1e-6)
