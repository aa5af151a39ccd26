"""Tests of harness.recording (Rerun 0.46 adapter): every log_* writes an .rrd that `rerun rrd verify` accepts, and
every recording opens on a layout whose every view matches logged data."""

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
    # rerun turns its analytics pipeline off when CI is set (re_analytics native/pipeline.rs).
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
        out.append({"iteration": i, "w_t": w_t, "w_s": 1000 - w_t, "g_deg_s": 1.0 / (i + 1),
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
    assert out.startswith(f"rerun-cli {recording.rr.__version__} ")


# -- no-op recorder -----------------------------------------------------------------------------------
def test_noop_recorder_does_nothing(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with Recorder.open() as rec:
        assert not rec.enabled
        rec.log_plan(synthetic_turn())
        rec.log_run(synthetic_run(2.0))
        rec.log_demonstrations([synthetic_turn()], [synthetic_turn()])
        rec.log_tuning_history(synthetic_history())
        rec.send_blueprint()
    rec.close()
    assert list(tmp_path.iterdir()) == []


# -- each log_* alone ---------------------------------------------------------------------------------
def test_log_plan_verifies(tmp_path):
    path = tmp_path / "plan.rrd"
    with Recorder.open(save_path=path) as rec:
        rec.log_plan(synthetic_turn())
    _assert_verifies(path)
    ents = set(iter_entity_paths(path))
    assert {"/plan/path", "/plan/bank_deg", "/plan/roll_rate_deg_s", "/plan/summary", "/"} <= ents


def test_log_run_verifies_and_groups_known_keys(tmp_path):
    path = tmp_path / "run.rrd"
    with Recorder.open(save_path=path) as rec:
        rec.log_run(synthetic_run(4.0), prefix="runs/a")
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
    _assert_verifies(path)
    ents = set(iter_entity_paths(path))
    for part in ("raw", "processed", "aligned"):
        assert {f"/demos/{part}/{i}/bank_deg" for i in range(3)} <= ents
    assert "/demos/raw/2/path" in ents


def test_log_tuning_history_verifies(tmp_path):
    path = tmp_path / "tune.rrd"
    with Recorder.open(save_path=path) as rec:
        rec.log_tuning_history(synthetic_history())
    _assert_verifies(path)
    ents = set(iter_entity_paths(path))
    assert {"/tuning/w_t", "/tuning/w_s", "/tuning/log10_ratio", "/tuning/g_deg_s", "/tuning/upsilon_deg_s/planned",
            "/tuning/upsilon_deg_s/flown", "/tuning/upsilon_deg_s/target", "/tuning/other/solve_time_ms"} <= ents


def test_everything_in_one_file_verifies(tmp_path):
    path = tmp_path / "all.rrd"
    with Recorder.open(save_path=path, recording_id="all-in-one") as rec:
        rec.log_plan(synthetic_turn())
        rec.log_run(synthetic_run(3.0), prefix="runs/r1")
        rec.log_run(synthetic_run(3.0, seed=2), prefix="runs/r2")
        rec.log_demonstrations([synthetic_turn()], [synthetic_turn()])
        rec.log_tuning_history(synthetic_history())
    _assert_verifies(path)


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
    assert {sid for sid in _store_ids(merged) if sid[0] == "Recording"} == {("Recording", "heliturn", "shared")}
    # rerun's own merge keeps each file's layout (two blueprints, each knowing one part): merge_rrd does not
    assert sum(sid[0] == "Blueprint" for sid in _store_ids(merged)) == 2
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
    assert not path.exists()  # renamed into place only on close: a previous recording would have survived
    (partial,) = tmp_path.glob(".killed.rrd.*.tmp")  # what the killed writer logged is beside it
    ok, out = verify_rrd(partial)
    assert not ok and "footer" in out.lower()  # never closed: no footer ...
    _assert_verifies(partial, check_footers=False)  # ... but everything logged is there and decodes
    ents = set(iter_entity_paths(partial))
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
    opened = time.perf_counter() - t0  # rerun may wait ~5 s for the first connection attempt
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


# -- layouts: every view of every recording shows logged data ---------------------------------------------
from harness.recording import blueprint_mismatches, merge_rrd, read_blueprint, read_recording  # noqa: E402
from tests.rrdhelp import ROOT, assert_layout_shows_data, scalars, screenshot, tab_names, texts  # noqa: E402


def synthetic_record(source: str = "flight.tlog"):
    """A FlightRecord of two turns at 35 m/s: a 90 deg right turn (t 10-30 s) and a 45 deg left one (t 45-55 s)."""
    from tuning.record import FlightRecord

    t = np.arange(0.0, 70.0, 0.1)
    v = 35.0
    phi = np.radians(25.0) * (np.sin(np.pi * (t - 10) / 20) ** 2 * ((t >= 10) & (t <= 30))
                              - np.sin(np.pi * (t - 45) / 10) ** 2 * ((t >= 45) & (t <= 55)))
    psi_dot = G_MPS2 * np.tan(phi) / v
    psi = np.concatenate([[0.0], np.cumsum(psi_dot[1:] * np.diff(t))])
    vn, ve = v * np.cos(psi), v * np.sin(psi)
    x = np.concatenate([[0.0], np.cumsum(vn[1:] * np.diff(t))])
    y = np.concatenate([[0.0], np.cumsum(ve[1:] * np.diff(t))])
    zero = np.zeros_like(t)
    return FlightRecord(t=t, x=x, y=y, z=zero - 300.0, vn=vn, ve=ve, vd=zero, phi=phi, theta=zero, psi=psi,
                        p=np.gradient(phi, t), q=zero, r=psi_dot, source=source, format="synthetic")


EXTRACT_ROWS = [
    {"source": "flight.tlog", "t_start_s": 10.0, "t_end_s": 30.0, "heading_change_deg": 90.0, "peak_bank_deg": 25.0,
     "mean_speed_kt": 68.0, "kept": True, "reason": "kept"},
    {"source": "flight.tlog", "t_start_s": 45.0, "t_end_s": 55.0, "heading_change_deg": -45.0,
     "peak_bank_deg": 25.0, "mean_speed_kt": 68.0, "kept": False, "reason": "heading change -45 deg outside 90 +- 15"},
]


def test_blueprint_check_catches_the_layout_that_opened_empty(tmp_path):
    """The bug of issue 13: a layout asking for /runs/run/... over runs logged under /runs/<name>/..."""
    import rerun as rr
    import rerun.blueprint as rrb

    path = tmp_path / "old.rrd"
    stream = rr.RecordingStream("heliturn", recording_id="old")
    stream.set_sinks(rr.FileSink(str(path)))
    stream.send_blueprint(rrb.Blueprint(rrb.TimeSeriesView(name="bank_deg", origin="/",
                                                           contents=["+ /runs/run/series/bank_deg/**"])))
    stream.send_columns("/runs/fly/series/bank_deg/truth", indexes=[rr.TimeColumn("sim_time", duration=[0.0, 1.0])],
                        columns=rr.Scalars.columns(scalars=[0.0, 1.0]))
    stream.log("/runs/fly/metrics", rr.TextDocument("x"), static=True)
    stream.flush()
    stream.disconnect()
    problems = blueprint_mismatches(path)
    assert len(problems) == 1 and "/runs/run/series/bank_deg/**" in problems[0]
    # a view that matches an entity without anything it can draw is caught too
    path2 = tmp_path / "doc.rrd"
    stream = rr.RecordingStream("heliturn", recording_id="doc")
    stream.set_sinks(rr.FileSink(str(path2)))
    stream.log("/runs/fly/metrics", rr.TextDocument("x"), static=True)
    stream.send_blueprint(rrb.Blueprint(rrb.TimeSeriesView(name="m", origin="/", contents=["+ /runs/fly/**"])))
    stream.flush()
    stream.disconnect()
    assert any("Scalars:scalars" in p for p in blueprint_mismatches(path2))


def test_recording_without_data_has_no_blueprint(tmp_path):
    path = tmp_path / "empty.rrd"
    with Recorder.open(save_path=path):
        pass
    assert read_blueprint(path) == ([], None)
    assert blueprint_mismatches(path) == [f"{path}: no blueprint"]


@pytest.mark.parametrize("kind", ["plan", "run", "demo", "tuning", "extraction"])
def test_each_layout_shows_what_was_logged(tmp_path, kind):
    path = tmp_path / f"{kind}.rrd"
    with Recorder.open(save_path=path) as rec:
        if kind == "plan":
            rec.log_plan(synthetic_turn())
        elif kind == "run":
            rec.log_run(synthetic_run(4.0), prefix="runs/fly")
        elif kind == "demo":
            raw = [synthetic_turn(150, dpsi_deg=80 + 5 * i, seed=i) for i in range(3)]
            rec.log_demonstrations(raw, [tr.resampled(100) for tr in raw])
        elif kind == "tuning":
            rec.log_tuning_history(synthetic_history())
        else:
            rec.log_extraction([synthetic_record()], EXTRACT_ROWS)
    views, timeline = assert_layout_shows_data(path)
    by_class = {}
    for v in views:
        by_class.setdefault(v.class_identifier, []).append(v)
    expected = {"plan": ("plan_time", {"TimeSeries": 3, "3D": 1, "TextDocument": 1}),
                "run": ("sim_time", {"TimeSeries": 8 + 3, "3D": 1, "TextDocument": 2, "TextLog": 1}),
                "demo": ("demo_time", {"TimeSeries": 3, "3D": 2}),
                "tuning": ("iteration", {"TimeSeries": 5}),
                "extraction": ("flight_time", {"TimeSeries": 4, "3D": 1, "TextDocument": 1, "TextLog": 1})}[kind]
    assert timeline == expected[0]
    assert {k: len(v) for k, v in by_class.items()} == expected[1]


def test_run_layout_asks_for_the_run_it_logged(tmp_path):
    path = tmp_path / "run.rrd"
    with Recorder.open(save_path=path) as rec:
        rec.log_run(synthetic_run(3.0), prefix="runs/my_turn")
    views, _ = assert_layout_shows_data(path)
    bank = next(v for v in views if v.name == "bank_deg")
    assert bank.queries == ["+ /runs/my_turn/series/bank_deg/**"]
    assert "my_turn" in tab_names(path)


def test_tuning_layout_shows_a_real_tuner_history(tmp_path):
    """The rows the tuner writes (wt/ws, g_deg_s, ...), not hand-made ones: ratio, upsilon and target per iteration."""
    from planner import Weights
    from tuning.tuners import SourceSample, bracket

    def source(w: Weights) -> SourceSample:  # upsilon rises with log10(w_t/w_s), like the planner's
        u = math.radians(20.0) * 10 ** (0.3 * w.log10_ratio)
        return SourceSample(upsilon=u, upsilon_planned=u)

    res = bracket(math.radians(12.0), source, rtol=1e-4)
    assert res.converged and len(res.history) >= 3
    path = tmp_path / "tune.rrd"
    with Recorder.open(save_path=path) as rec:
        rec.log_tuning_history(res.history, prefix="tuning/planned", target_upsilon_deg_s=12.0)
    assert_layout_shows_data(path)
    ents = read_recording(path)
    for e in ("/tuning/planned/log10_ratio", "/tuning/planned/upsilon_deg_s/planned",
              "/tuning/planned/upsilon_deg_s/target", "/tuning/planned/g_deg_s"):
        assert "Scalars:scalars" in ents[e].components and ents[e].timelines == {"iteration"}, e
    assert "/tuning/planned/upsilon_deg_s/flown" not in ents  # a planned-only history has no flown upsilon
    assert scalars(path, "/tuning/planned/upsilon_deg_s/target") == pytest.approx([12.0] * len(res.history))


def test_log_extraction_marks_each_candidate_window_with_its_verdict(tmp_path):
    path = tmp_path / "extract.rrd"
    with Recorder.open(save_path=path) as rec:
        rec.log_extraction([synthetic_record()], EXTRACT_ROWS)
    _assert_verifies(path)
    assert_layout_shows_data(path)
    ents = read_recording(path)
    f = "/extract/flight_tlog"
    for key in ("bank_deg", "heading_deg", "speed_kt"):
        assert ents[f"{f}/{key}/log"].timelines == {"flight_time"}
        assert f"{f}/{key}/c0" in ents and f"{f}/{key}/c1" in ents
    assert {f"{f}/path/log", f"{f}/path/c0", f"{f}/path/c1", f"{f}/candidates"} <= set(ents)
    verdict = np.array(scalars(path, f"{f}/verdict"))
    t = synthetic_record().t
    assert verdict.size == t.size
    assert np.all(verdict[(t >= 10) & (t <= 30)] == 1.0)
    assert np.all(verdict[(t >= 45) & (t <= 55)] == -1.0)
    assert np.all(verdict[(t < 10) | ((t > 30) & (t < 45)) | (t > 55)] == 0.0)
    # the whole log: 70 s of bank, in degrees
    bank = np.array(scalars(path, f"{f}/bank_deg/log"))
    assert bank.size == t.size and bank.max() == pytest.approx(25.0, abs=0.1)
    assert np.array(scalars(path, f"{f}/bank_deg/c1")).min() == pytest.approx(-25.0, abs=0.1)
    logged = texts(path, f"{f}/verdicts")
    assert len(logged) == 2
    assert logged[0].startswith("#0 10.0-30.0 s: kept")
    assert "rejected (heading change -45 deg outside 90 +- 15)" in logged[1]


def test_log_extraction_finds_rows_by_file_name_and_keeps_two_flights_apart(tmp_path):
    path = tmp_path / "two.rrd"
    rows = [dict(r, source="/logs/a/flight.tlog") for r in EXTRACT_ROWS]
    with Recorder.open(save_path=path) as rec:
        rec.log_extraction([synthetic_record("flight.tlog"), synthetic_record("/other/flight.tlog")], rows)
    assert_layout_shows_data(path)
    ents = set(read_recording(path))
    # two records named flight.tlog: two flights, each with the candidates of its file name
    assert {"/extract/flight_tlog/verdict", "/extract/flight_tlog_2/verdict"} <= ents
    assert "/extract/flight_tlog_2/bank_deg/c1" in ents
    assert {"extract/flight_tlog", "extract/flight_tlog_2"} <= tab_names(path)


def test_merged_recording_has_one_tab_per_run(tmp_path):
    files = []
    for name in ("left90", "right90", "right45"):
        files.append(tmp_path / f"{name}.rrd")
        with Recorder.open(save_path=files[-1], recording_id="suite") as rec:
            rec.log_run(synthetic_run(3.0), prefix=f"runs/{name}")
    merged = merge_rrd(files, tmp_path / "all.rrd")
    _assert_verifies(merged)
    views, timeline = assert_layout_shows_data(merged)
    assert timeline == "sim_time"
    assert {sid for sid in _store_ids(merged) if sid[0] == "Recording"} == {("Recording", "heliturn", "suite")}
    from rerun.chunk import RrdReader

    assert len(RrdReader(str(merged)).blueprints()) == 1  # the inputs' own layouts are not copied
    assert {"left90", "right90", "right45"} <= tab_names(merged)
    banks = [v for v in views if v.name == "bank_deg"]
    assert sorted(q for v in banks for q in v.queries) == [f"+ /runs/{n}/series/bank_deg/**"
                                                            for n in ("left90", "right45", "right90")]
    assert not list(tmp_path.glob(".all.rrd.*"))  # the temporary file was renamed into place


def test_merge_rrd_names_an_unreadable_input(tmp_path):
    bad = tmp_path / "bad.rrd"
    bad.write_bytes(b"not an rrd")
    with pytest.raises(OSError, match="bad.rrd: not a readable Rerun recording"):
        merge_rrd([bad], tmp_path / "out.rrd")
    assert not (tmp_path / "out.rrd").exists()


def test_demo_layout_has_demonstrations_both_tuning_histories_and_every_run(tmp_path):
    runs = []
    for name in ("val_a", "val_b"):
        runs.append(tmp_path / f"{name}.rrd")
        with Recorder.open(save_path=runs[-1], recording_id="demo") as rec:
            rec.log_run(synthetic_run(3.0), prefix=f"runs/{name}")
    path = tmp_path / "heliturn.rrd"
    with Recorder.open(save_path=path, recording_id="demo") as rec:
        raw = [synthetic_turn(150, seed=i) for i in range(2)]
        rec.log_demonstrations(raw, raw)
        rec.log_tuning_history(synthetic_history(), prefix="tuning/planned")
        rec.log_tuning_history(synthetic_history(), prefix="tuning/flown")
        rec.include_rrd(runs)
    _assert_verifies(path)
    _, timeline = assert_layout_shows_data(path)
    assert timeline == "demo_time"  # the first tab's
    names = tab_names(path)
    assert {"demonstrations", "I raw", "II smoothed", "III time-aligned", "tuning/planned [timeline iteration]",
            "tuning/flown [timeline iteration]", "val_a [timeline sim_time]", "val_b [timeline sim_time]"} <= names


@pytest.mark.slow
def test_fly_recording_shows_data_in_the_real_viewer(tmp_path):
    from harness.cli import main

    rrd = tmp_path / "fly.rrd"
    rc = main(["fly", "--heading-change-deg", "90", "--airspeed-kt", "70", "--save", str(rrd)])
    assert rc == 0
    assert_layout_shows_data(rrd)
    # an all-empty layout scores ~0.0003; a run view with plan, truth and estimate 0.002-0.01
    assert screenshot(rrd, tmp_path / "fly.png") > 0.002


# -- what the CLI writes: every recording a user opens shows data ----------------------------------------
BUNDLED_LOG = ROOT / "tuning" / "data" / "demos" / "flight_0.tlog"


def _cli(argv, capsys):
    from tests.clihelp import run_cli

    return run_cli(argv, capsys)


def test_plan_save_opens_on_the_plan(tmp_path, capsys):
    rrd = tmp_path / "plan.rrd"
    rc, _, err = _cli(["plan", "--heading-change-deg", "90", "--airspeed-kt", "70", "--wt", "970", "--ws", "30",
                       "--save", str(rrd)], capsys)
    assert rc == 0, err
    _, timeline = assert_layout_shows_data(rrd)
    assert timeline == "plan_time"


def test_extract_save_shows_the_log_and_every_candidate_with_its_verdict(tmp_path, capsys):
    import json

    rrd = tmp_path / "extract.rrd"
    rc, out, err = _cli(["extract", str(BUNDLED_LOG), "-o", str(tmp_path / "d.json"), "--json", "--save", str(rrd)],
                        capsys)
    assert rc == 0, err
    turns = json.loads(out)["turns"]
    assert any(t["kept"] for t in turns) and any(not t["kept"] for t in turns)  # the log has both
    _, timeline = assert_layout_shows_data(rrd)
    assert timeline == "flight_time"
    assert {"extract/flight_0_tlog", "demonstrations [timeline demo_time]"} <= tab_names(rrd)
    logged = texts(rrd, "/extract/flight_0_tlog/verdicts")
    assert len(logged) == len(turns)
    for turn in turns:
        word = "kept" if turn["kept"] else "rejected"
        assert any(f"{turn['t_start_s']:.1f}-{turn['t_end_s']:.1f} s: {word} ({turn['reason']})" in t
                   for t in logged), turn


def test_tune_save_shows_ratio_upsilon_and_target_per_iteration(tmp_path, capsys):
    import json

    demos, rrd = tmp_path / "d.json", tmp_path / "tune.rrd"
    assert _cli(["extract", str(BUNDLED_LOG), "-o", str(demos)], capsys)[0] == 0
    rc, out, err = _cli(["tune", str(demos), "-o", str(tmp_path / "w.toml"), "--json", "--save", str(rrd)], capsys)
    assert rc == 0, err
    res = json.loads(out)
    views, timeline = assert_layout_shows_data(rrd)
    assert timeline == "iteration"
    queries = {q for v in views for q in v.queries}
    assert {"+ /tuning/log10_ratio", "+ /tuning/upsilon_deg_s/**", "+ /tuning/g_deg_s"} <= queries
    ratio = scalars(rrd, "/tuning/log10_ratio")
    assert len(ratio) == res["planner_solves"] >= 3  # one row per tuner iteration
    assert ratio[-1] == pytest.approx(res["log10_ratio"])
    assert scalars(rrd, "/tuning/upsilon_deg_s/target") == pytest.approx([res["upsilon_target_deg_s"]] * len(ratio))
    assert scalars(rrd, "/tuning/upsilon_deg_s/planned")[-1] == pytest.approx(res["upsilon_learned_deg_s"])


@pytest.mark.slow
def test_regress_save_merges_the_runs_with_one_tab_each(tmp_path, capsys):
    rrd = tmp_path / "suite.rrd"
    rc, _, err = _cli(["regress", str(ROOT / "scenarios"), "--filter", "*90_70kt_calm", "--record-dir",
                       str(tmp_path / "runs"), "--save", str(rrd), "--quiet", "--workers", "2"], capsys)
    assert rc == 0, err
    assert_layout_shows_data(rrd)
    assert {"left90_70kt_calm", "right90_70kt_calm"} <= tab_names(rrd)


def test_estimate_path_starts_at_the_first_gnss_fix(tmp_path, monkeypatch):
    """Before its first GNSS fix the filter holds the origin: that point is not drawn as part of its 3-D path
    (it drew a line from z = 0 up to the flight), while the truth's path and every time series keep all samples."""
    run = synthetic_run(4.0)
    t = run.truth["t_s"]
    first_fix = 7
    run.sensors["gps_x_m"][:first_fix] = np.nan
    run.sensors["gps_x_m"][first_fix] = 1.0
    run.sensors["t_s"] = t + 2e-15  # sensor and estimate clocks that differ by rounding only
    for k in ("x_m", "y_m", "z_m"):
        run.estimate[k][:first_fix] = 0.0
    drawn: dict[str, np.ndarray] = {}
    orig = Recorder._path

    def spy(self, path, xyz, color, label):
        drawn[path] = np.array(xyz)
        return orig(self, path, xyz, color, label)

    monkeypatch.setattr(Recorder, "_path", spy)
    with Recorder.open(save_path=tmp_path / "run.rrd") as rec:
        rec.log_run(run, prefix="runs/a")
    est = drawn["runs/a/path/estimate"]
    assert np.isnan(est[:first_fix]).all() and np.isfinite(est[first_fix:]).all()
    assert np.isfinite(drawn["runs/a/path/truth"]).all()
    _assert_verifies(tmp_path / "run.rrd")
