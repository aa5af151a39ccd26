"""Tests of harness.recording (Rerun 0.41 adapter): every log_* writes an .rrd that `rerun rrd verify` accepts."""

from __future__ import annotations

import math
import re
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from harness import recording
from harness.recording import Recorder, euler_to_quat_xyzw, iter_entity_paths, verify_rrd
from harness.sim.types import ExitStatus, RunResult
from planner.types import G_MPS2, KT_TO_MPS, Trajectory


@pytest.fixture(autouse=True)
def _no_analytics_strict(monkeypatch):
    # rerun 0.41 turns its analytics pipeline off when CI is set (re_analytics native/pipeline.rs).
    monkeypatch.setenv("CI", "1")
    # Strict mode: a misused rerun API raises instead of only warning, so these tests see it.
    was = recording.rr.strict_mode()
    recording.rr.set_strict_mode(True)
    yield
    recording.rr.set_strict_mode(was)


def synthetic_turn(n: int = 200, airspeed_kt: float = 70.0, dpsi_deg: float = 90.0, seed: int = 0) -> Trajectory:
    """A coordinated right turn with a smooth sin^2 bank profile, integrated in NED."""
    rng = np.random.default_rng(seed)
    v = airspeed_kt * KT_TO_MPS
    duration = 20.0 + rng.uniform(0, 2)
    t = np.linspace(0.0, duration, n)
    shape = np.sin(np.pi * t / duration) ** 2
    # scale the bank so that the integrated heading change is dpsi
    psi_dot_unit = G_MPS2 / v * np.tan(np.radians(25.0) * shape)
    k = math.radians(dpsi_deg) / np.trapezoid(psi_dot_unit, t)
    phi = np.arctan(k * np.tan(np.radians(25.0) * shape))
    psi_dot = G_MPS2 / v * np.tan(phi)
    psi = np.concatenate([[0.0], np.cumsum(0.5 * (psi_dot[1:] + psi_dot[:-1]) * np.diff(t))])
    x = np.concatenate([[0.0], np.cumsum(v * np.cos(psi[:-1]) * np.diff(t))])
    y = np.concatenate([[0.0], np.cumsum(v * np.sin(psi[:-1]) * np.diff(t))])
    z = np.full(n, -304.8)
    return Trajectory(t, x, y, z, psi, phi, np.gradient(phi, t), np.full(n, v), meta={"source": "synthetic"})


def synthetic_run(duration_s: float = 60.0, rate_hz: float = 50.0, seed: int = 1) -> RunResult:
    rng = np.random.default_rng(seed)
    plan = synthetic_turn(400)
    n = int(duration_s * rate_hz)
    t = np.arange(n) / rate_hz
    tp = np.clip(t - 5.0, 0, plan.t[-1])  # the turn starts at sim time 5 s
    noise = lambda s: rng.normal(0, s, n)  # noqa: E731
    truth = {
        "t_s": t,
        "x_m": np.interp(tp, plan.t, plan.x),
        "y_m": np.interp(tp, plan.t, plan.y),
        "z_m": np.full(n, -304.8),
        "phi_deg": np.degrees(np.interp(tp, plan.t, plan.phi)) + noise(0.3),
        "theta_deg": np.full(n, 2.0),
        "psi_deg": (np.degrees(np.interp(tp, plan.t, plan.psi)) + 180) % 360 - 180,
        "phi_dot_deg_s": np.degrees(np.interp(tp, plan.t, plan.phi_dot)) + noise(0.5),
        "beta_deg": noise(0.5),
        "alt_ft": 1000 + noise(2.0),
        "airspeed_kt": 70 + noise(0.3),
        "cross_track_m": noise(1.0),
        "rotor_rpm": np.full(n, 324.0),  # not a known quantity -> 'other'
    }
    estimate = {k: (v + noise(0.2) if k != "t_s" else v) for k, v in truth.items() if k != "rotor_rpm"}
    estimate["bank_cmd_deg"] = truth["phi_deg"] + noise(0.1)
    gps_mask = (np.arange(n) % 10) == 0  # 5 Hz GPS, NaN between fixes
    sensors = {
        "t_s": t,
        "gyro_x_dps": truth["phi_dot_deg_s"] + noise(1.0),
        "gyro_y_dps": noise(1.0),
        "gyro_z_dps": noise(1.0),
        "accel_x_mps2": noise(0.1),
        "gps_x_m": np.where(gps_mask, truth["x_m"] + noise(2.0), np.nan),
        "gps_y_m": np.where(gps_mask, truth["y_m"] + noise(2.0), np.nan),
        "gps_z_m": np.where(gps_mask, truth["z_m"] + noise(3.0), np.nan),
        "airspeed_kt": np.where(gps_mask, truth["airspeed_kt"] + noise(1.0), np.nan),
        "baro_alt_m": 304.8 + noise(1.0),
    }
    link = {"t_s": t, "rtt_ms": 1 + rng.random(n), "messages_dropped": 0, "bytes_sent": 123456}
    return RunResult(ExitStatus.COMPLETED, "ok", plan, truth, estimate, sensors, metrics={"plan_t0_s": 5.0,
                     "rms_cross_track_m": 1.0}, link_stats=link, seed=seed)


def synthetic_history(n: int = 8) -> list[dict]:
    out = []
    w_t = 500.0
    for i in range(n):
        w_t = min(w_t * 1.2, 990.0)
        out.append({"iteration": i, "w_t": w_t, "w_s": 1000 - w_t, "g": 1.0 / (i + 1),
                    "upsilon_planned_deg_s": 12 - i * 0.5, "upsilon_flown_deg_s": (13 - i * 0.5) if i % 2 else None,
                    "upsilon_target_deg_s": 9.0, "solve_time_ms": 20.0 + i})
    return out


def _assert_verifies(path: Path, **kw) -> None:
    ok, out = verify_rrd(path, **kw)
    assert ok, out


# -- pure helpers -----------------------------------------------------------------------------------
def test_quaternion_matches_scipy_zyx_euler():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(3)
    ang = rng.uniform(-1.5, 1.5, (50, 3))  # phi, theta, psi
    q = euler_to_quat_xyzw(ang[:, 0], ang[:, 1], ang[:, 2])
    ref = Rotation.from_euler("ZYX", ang[:, ::-1]).as_quat()  # xyzw
    assert np.allclose(np.abs(np.sum(q * ref, axis=1)), 1.0, atol=1e-12)
    # heading 90 deg turns the body nose (x) to east (NED y)
    r = Rotation.from_quat(euler_to_quat_xyzw(0.0, 0.0, math.pi / 2))
    assert np.allclose(r.apply([1, 0, 0]), [0, 1, 0], atol=1e-12)


def test_verify_rejects_garbage_and_missing(tmp_path):
    bad = tmp_path / "bad.rrd"
    bad.write_bytes(b"not an rrd file at all")
    ok, out = verify_rrd(bad)
    assert not ok and out
    ok, out = verify_rrd(tmp_path / "nope.rrd")
    assert not ok and "no such file" in out


def test_rerun_executable_is_the_wheels():
    exe = recording.find_rerun_executable()
    out = subprocess.run([str(exe), "--version"], capture_output=True, text=True, env={"CI": "1"}).stdout
    assert out.startswith("rerun-cli 0.41.")


# -- no-op recorder -----------------------------------------------------------------------------------
def test_noop_recorder_does_nothing(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with Recorder.open() as rec:
        assert not rec.enabled
        rec.log_plan(synthetic_turn())
        rec.log_run(synthetic_run(2.0))
        rec.log_demonstrations([synthetic_turn()], [synthetic_turn()])
        rec.log_tuning_history(synthetic_history())
        rec.send_default_blueprint("all")
    rec.close()
    assert list(tmp_path.iterdir()) == []


# -- each log_* alone ---------------------------------------------------------------------------------
def test_log_plan_verifies(tmp_path):
    path = tmp_path / "plan.rrd"
    with Recorder.open(save_path=path) as rec:
        rec.log_plan(synthetic_turn())
        rec.send_default_blueprint("plan")
    _assert_verifies(path)
    ents = set(iter_entity_paths(path))
    assert {"/plan/path", "/plan/bank_deg", "/plan/roll_rate_deg_s", "/plan/summary", "/"} <= ents


def test_log_run_verifies_and_groups_known_keys(tmp_path):
    path = tmp_path / "run.rrd"
    with Recorder.open(save_path=path) as rec:
        rec.log_run(synthetic_run(4.0), prefix="runs/a")
        rec.send_default_blueprint("run")
    _assert_verifies(path)
    ents = set(iter_entity_paths(path))
    expected = {
        "/runs/a/series/bank_deg/plan", "/runs/a/series/bank_deg/truth", "/runs/a/series/bank_deg/estimate",
        "/runs/a/series/bank_deg/command", "/runs/a/series/roll_rate_deg_s/truth",
        "/runs/a/series/sideslip_deg/truth", "/runs/a/series/altitude_ft/truth",
        "/runs/a/series/airspeed_kt/sensor", "/runs/a/series/heading_deg/estimate",
        "/runs/a/truth/body", "/runs/a/truth/body/fuselage", "/runs/a/estimate/body",
        "/runs/a/path/plan", "/runs/a/path/truth", "/runs/a/path/estimate", "/runs/a/gps_fixes",
        "/runs/a/sensors/gyro_dps/x", "/runs/a/sensors/accel_mps2/x", "/runs/a/sensors/baro_alt_m",
        "/runs/a/other/rotor_rpm/truth", "/runs/a/link/rtt_ms", "/runs/a/link_stats", "/runs/a/metrics",
        "/runs/a/status",
    }
    assert expected <= ents, sorted(expected - ents)


def test_log_demonstrations_verifies(tmp_path):
    path = tmp_path / "demo.rrd"
    raw = [synthetic_turn(150, dpsi_deg=80 + 5 * i, seed=i) for i in range(3)]
    with Recorder.open(save_path=path) as rec:
        rec.log_demonstrations(raw, [tr.resampled(100) for tr in raw])
        rec.send_default_blueprint("demo")
    _assert_verifies(path)
    ents = set(iter_entity_paths(path))
    for part in ("raw", "processed", "aligned"):
        assert {f"/demos/{part}/{i}/bank_deg" for i in range(3)} <= ents
    assert "/demos/raw/2/path" in ents


def test_log_tuning_history_verifies(tmp_path):
    path = tmp_path / "tune.rrd"
    with Recorder.open(save_path=path) as rec:
        rec.log_tuning_history(synthetic_history())
        rec.send_default_blueprint("tuning")
    _assert_verifies(path)
    ents = set(iter_entity_paths(path))
    assert {"/tuning/w_t", "/tuning/w_s", "/tuning/log10_ratio", "/tuning/g", "/tuning/upsilon_deg_s/planned",
            "/tuning/upsilon_deg_s/flown", "/tuning/upsilon_deg_s/target", "/tuning/other/solve_time_ms"} <= ents


def test_everything_in_one_file_verifies(tmp_path):
    path = tmp_path / "all.rrd"
    with Recorder.open(save_path=path, recording_id="all-in-one") as rec:
        rec.log_plan(synthetic_turn())
        rec.log_run(synthetic_run(3.0), prefix="runs/r1")
        rec.log_run(synthetic_run(3.0, seed=2), prefix="runs/r2")
        rec.log_demonstrations([synthetic_turn()], [synthetic_turn()])
        rec.log_tuning_history(synthetic_history())
        rec.send_default_blueprint("all")
    _assert_verifies(path)


def test_unknown_blueprint_kind_is_rejected(tmp_path):
    with Recorder.open(save_path=tmp_path / "x.rrd") as rec:
        with pytest.raises(ValueError, match="blueprint kind 'map' is not one of"):
            rec.send_default_blueprint("map")


# -- multi-recorder merge -----------------------------------------------------------------------------
def test_two_recorders_same_id_merge_into_one_recording(tmp_path):
    a, b, merged = tmp_path / "a.rrd", tmp_path / "b.rrd", tmp_path / "ab.rrd"
    with Recorder.open(save_path=a, recording_id="shared") as ra:
        ra.log_plan(synthetic_turn())
    with Recorder.open(save_path=b, recording_id="shared") as rb:
        rb.log_tuning_history(synthetic_history())
    exe = str(recording.find_rerun_executable())
    subprocess.run([exe, "rrd", "merge", str(a), str(b), "-o", str(merged)], check=True, capture_output=True,
                   env={"CI": "1"})
    _assert_verifies(merged)
    assert _store_ids(merged) == {("Recording", "heliturn", "shared")}
    ents = set(iter_entity_paths(merged))
    assert {"/plan/path", "/tuning/w_t"} <= ents


def _store_ids(rrd: Path) -> set[tuple[str, str, str]]:
    printed = subprocess.run([str(recording.find_rerun_executable()), "rrd", "print", str(rrd)], capture_output=True,
                             text=True, env={"CI": "1"}).stdout
    return set(re.findall(r'StoreId\(\s*(\w+),\s*"([^"]+)",\s*"([^"]+)"', printed))


def test_two_live_recorders_same_id_merge_in_one_viewer_recording(tmp_path):
    # `rerun --save FILE` is a headless gRPC server that writes what viewers would see.
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    live = tmp_path / "live.rrd"
    srv = subprocess.Popen([str(recording.find_rerun_executable()), "--bind", "127.0.0.1", "--port", str(port),
                            "--save", str(live)], env={"CI": "1"}, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL)
    try:
        url = f"rerun+http://127.0.0.1:{port}/proxy"
        deadline = time.monotonic() + 20
        while True:  # wait for the server to listen
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            assert time.monotonic() < deadline and srv.poll() is None, "rerun --save server did not start"
            time.sleep(0.05)
        with Recorder.open(recording_id="live", connect=url) as a:
            a.log_plan(synthetic_turn())
        with Recorder.open(recording_id="live", connect=url) as b:
            b.log_tuning_history(synthetic_history())
        time.sleep(0.5)
    finally:
        srv.send_signal(signal.SIGINT)
        try:
            srv.wait(timeout=10)
        except subprocess.TimeoutExpired:
            srv.kill()
            srv.wait()
    _assert_verifies(live, check_footers=False)  # the server was interrupted: no footer
    assert {sid for sid in _store_ids(live) if sid[0] == "Recording"} == {("Recording", "heliturn", "live")}
    assert {"/plan/path", "/tuning/w_t"} <= set(iter_entity_paths(live))


# -- durability ---------------------------------------------------------------------------------------
def test_partial_file_of_killed_writer_is_readable(tmp_path):
    path = tmp_path / "killed.rrd"
    marker = tmp_path / "logged.txt"
    script = textwrap.dedent(f"""
        import sys, time
        sys.path.insert(0, {str(Path(__file__).resolve().parents[1])!r})
        from tests.test_recording import synthetic_turn, synthetic_history
        from harness.recording import Recorder
        rec = Recorder.open(save_path={str(path)!r})
        rec.log_plan(synthetic_turn())
        rec.log_tuning_history(synthetic_history())
        open({str(marker)!r}, "w").write("done")
        time.sleep(60)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], env={"CI": "1", "PATH": "/usr/bin:/bin"})
    try:
        deadline = time.monotonic() + 60
        while not marker.exists():
            assert proc.poll() is None, "logging subprocess exited early"
            assert time.monotonic() < deadline, "logging subprocess too slow"
            time.sleep(0.05)
    finally:
        proc.kill()
        proc.wait()
    assert proc.returncode == -9
    ok, out = verify_rrd(path)
    assert not ok and "footer" in out.lower()  # never closed: no footer ...
    _assert_verifies(path, check_footers=False)  # ... but everything logged is there and decodes
    ents = set(iter_entity_paths(path))
    assert {"/plan/path", "/plan/summary", "/tuning/upsilon_deg_s/target"} <= ents


# -- speed --------------------------------------------------------------------------------------------
def test_log_run_60s_at_50hz_timing(tmp_path, capsys):
    result = synthetic_run(60.0, 50.0)
    path = tmp_path / "long.rrd"
    with Recorder.open(save_path=path) as rec:
        t0 = time.perf_counter()
        rec.log_run(result, prefix="runs/first")
        cold = time.perf_counter() - t0
        t0 = time.perf_counter()
        rec.log_run(result, prefix="runs/second")
        warm = time.perf_counter() - t0
    with capsys.disabled():
        print(f"\nlog_run 60 s @ 50 Hz ({result.truth['t_s'].size} samples): first {cold * 1e3:.1f} ms, "
              f"second {warm * 1e3:.1f} ms, file {path.stat().st_size / 1e6:.2f} MB (target < 500 ms)")
    _assert_verifies(path)


@pytest.mark.slow
def test_unreachable_viewer_does_not_block_logging_or_lose_the_file(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed again: nothing listens there
    path = tmp_path / "both.rrd"
    t0 = time.perf_counter()
    rec = Recorder.open(save_path=path, connect=f"rerun+http://127.0.0.1:{port}/proxy")
    opened = time.perf_counter() - t0  # rerun 0.41 waits ~5 s for the first connection attempt
    rec.log_plan(synthetic_turn())
    rec.log_run(synthetic_run(5.0))
    logged = time.perf_counter() - t0 - opened
    rec.close()
    closed = time.perf_counter() - t0 - opened - logged
    assert opened < 10.0, f"open() took {opened:.1f} s"
    assert logged < 2.0, f"logging blocked {logged:.1f} s on a missing viewer"
    assert closed < 10.0, f"close() took {closed:.1f} s"
    _assert_verifies(path)
    assert "/runs/run/series/bank_deg/truth" in set(iter_entity_paths(path))
