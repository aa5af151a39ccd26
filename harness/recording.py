"""Rerun adapter: the only heliturn module that imports ``rerun`` (pinned to rerun-sdk 0.46).

Everything is logged in the run's NED frame (x north, y east, z down, metres);
the world root ``/`` carries ``rr.ViewCoordinates.FRD`` (X forward = north,
Y right = east, Z down), so the 3D view shows north/east/down with "up" = -z
without touching the data. Angles are logged in degrees, rates in deg/s,
altitude in ft, airspeed in kt, as the entity names say (``bank_deg``,
``roll_rate_deg_s``, ...).

Size (~1,000 lines): every kind of recording heliturn writes (plans, runs,
demonstrations, tuning histories, extraction reports) and the layouts built
from what was logged. It stays one module because DESIGN.md gives rerun a
single adapter module (a test holds that), and the layouts must know the
entity paths the loggers write.

Timelines
---------
``plan_time``  (duration, s)  planner trajectories, t = 0 at the plan's first node.
``sim_time``   (duration, s)  closed-loop runs, the run's ``t_s``.
``demo_time``  (duration, s)  demonstrations (raw / processed / aligned).
``iteration``  (sequence)     tuner history.
``flight_time`` (duration, s) flight logs read for extraction, the record's own ``t``.

Entity layout
-------------
``<plan>/path``, ``<plan>/bank_deg``, ``<plan>/roll_rate_deg_s``, ``<plan>/heading_deg``, ``<plan>/summary``.
``<run>/path/{plan,truth,estimate}``, ``<run>/{truth,estimate}/body`` (pose),
``<run>/series/<quantity>/<source>`` with source in plan/truth/estimate/command/sensor,
``<run>/sensors/<sensor>_<unit>/<axis>``, ``<run>/gps_fixes``, ``<run>/link/<key>``,
``<run>/link_stats``, ``<run>/metrics``, ``<run>/status``, ``<run>/other/<key>/<source>``.
``<demos>/{raw,processed,aligned}/<i>/{path,bank_deg}``.
``<tuning>/{w_t,w_s,log10_ratio,g_deg_s}``, ``<tuning>/upsilon_deg_s/{planned,flown,target}``, ``<tuning>/other/<key>``.
``<extract>/<flight>/{bank_deg,heading_deg,speed_kt}/{log,c<j>}``, ``<extract>/<flight>/path/{log,c<j>}``,
``<extract>/<flight>/{verdict,verdicts,candidates}``.

Layout (blueprint)
------------------
Built from the entity paths a recording holds (:func:`blueprint_for`) and sent when the Recorder closes:
one tab per plan, extracted flight, demonstration set, tuning history and run. ``merge_rrd`` and
``Recorder.include_rrd`` copy other files' data and lay out the union, so a merged recording has one
tab per run. :func:`blueprint_mismatches` reads a file back with rerun's ``RrdReader`` and lists every
view rule that matches no entity the view can draw.

Several recorders (threads or processes) that use the same ``app_id`` and
``recording_id`` produce ONE recording: streamed to the same viewer they merge
live; saved to separate files they merge when opened together
(``rerun a.rrd b.rrd``) or with ``rerun rrd merge a.rrd b.rrd -o all.rrd``.

Durability: each ``log_*`` call ends with a flush, so what was logged before a
crash is already in the ``.rrd`` (the OS page cache). A file whose writer died
has no RRD footer: ``verify_rrd(path, check_footers=False)`` accepts it and the
viewer loads it; ``rerun rrd optimize`` or ``migrate`` can add the footer.

Analytics: rerun (0.41 and 0.46 alike) has no ``RERUN_ANALYTICS`` switch. Its analytics
pipeline is off when ``analytics_enabled`` is false in the user's
``~/.config/rerun/analytics.json`` (``rerun analytics disable``) or when the
environment variable ``CI`` is set (any value). This module sets ``CI=1`` in
the environment of every rerun process it starts (``rerun rrd verify`` and a
spawned viewer); it does not change the calling process's environment.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from rerun.chunk import RrdReader

from planner.atomic import check_output_path
from planner.types import KT_TO_MPS

PLAN_TIME = "plan_time"
SIM_TIME = "sim_time"
DEMO_TIME = "demo_time"
FLIGHT_TIME = "flight_time"
ITERATION = "iteration"
DEFAULT_GRPC_URL = "rerun+http://127.0.0.1:9876/proxy"
NO_ANALYTICS_ENV = {"CI": "1"}

# AH-1S fuselage ~13.6 m long, ~1 m wide, ~2 m tall (half sizes, body FRD frame, m).
BODY_HALF_SIZES_M = (6.8, 0.5, 1.0)

COLORS = {
    "plan": (90, 140, 255),
    "truth": (40, 200, 90),
    "estimate": (255, 150, 30),
    "command": (200, 80, 220),
    "sensor": (150, 150, 150),
    "target": (230, 60, 60),
}

# Truth/estimate key -> (quantity group, source override or None). The group order
# here is the panel order of the run blueprint.
RUN_QUANTITIES: dict[str, tuple[str, str | None]] = {
    "phi_deg": ("bank_deg", None),
    "bank_cmd_deg": ("bank_deg", "command"),
    "phi_dot_deg_s": ("roll_rate_deg_s", None),
    "beta_deg": ("sideslip_deg", None),
    "alt_ft": ("altitude_ft", None),
    "airspeed_kt": ("airspeed_kt", None),
    "psi_deg": ("heading_deg", None),
    "theta_deg": ("pitch_deg", None),
    "cross_track_m": ("cross_track_m", None),
}
GROUP_ORDER = ("bank_deg", "roll_rate_deg_s", "sideslip_deg", "altitude_ft", "airspeed_kt", "heading_deg",
               "pitch_deg", "cross_track_m")
# Sensor key -> quantity group (plotted as points over the truth/estimate lines).
SENSOR_QUANTITIES = {"airspeed_kt": "airspeed_kt", "alt_ft": "altitude_ft", "baro_alt_ft": "altitude_ft"}
POSITION_KEYS = ("x_m", "y_m", "z_m")
EULER_KEYS = ("phi_deg", "theta_deg", "psi_deg")
_AXIS_KEY = re.compile(r"^(?P<name>[a-z0-9]+)_(?P<axis>[xyz])_(?P<unit>[a-z0-9_]+)$")


def _first_fix_s(sens: dict[str, np.ndarray]) -> float | None:
    """Sim time [s] of the first GNSS fix among the recorded sensor readings (None: no GNSS readings recorded)."""
    t = sens.get("t_s")
    x = sens.get("gps_x_m")
    if t is None or x is None or x.shape != t.shape:
        return None
    fixed = np.flatnonzero(np.isfinite(x))
    return float(t[fixed[0]]) if fixed.size else None


class RerunNotFound(FileNotFoundError):
    """The ``rerun`` executable of the installed rerun-sdk wheel could not be found."""


class ViewerUnavailable(ConnectionError):
    """A spawned Rerun viewer did not come up (e.g. no display and no GPU in a container)."""


def euler_to_quat_xyzw(phi_rad: Any, theta_rad: Any, psi_rad: Any) -> np.ndarray:
    """Quaternion (x, y, z, w) of the body-to-NED rotation ``R_nb = Rz(psi) Ry(theta) Rx(phi)``.

    Parameters are radians, scalars or arrays of shape (n,); returns shape (n, 4) (or (4,) for scalars).
    """
    h_phi, h_th, h_psi = (np.asarray(a, dtype=float) / 2.0 for a in (phi_rad, theta_rad, psi_rad))
    cf, sf, ct, st, cp, sp = np.cos(h_phi), np.sin(h_phi), np.cos(h_th), np.sin(h_th), np.cos(h_psi), np.sin(h_psi)
    w = cf * ct * cp + sf * st * sp
    x = sf * ct * cp - cf * st * sp
    y = cf * st * cp + sf * ct * sp
    z = cf * ct * sp - sf * st * cp
    return np.stack([x, y, z, w], axis=-1)


def find_rerun_executable() -> Path:
    """The ``rerun`` binary shipped in the rerun-sdk wheel (rerun_cli/rerun), else the venv's ``bin/rerun``."""
    tried: list[str] = []
    try:
        import rerun_cli

        exe = Path(rerun_cli.__file__).parent / ("rerun.exe" if sys.platform.startswith("win") else "rerun")
        tried.append(str(exe))
        if exe.is_file():
            return exe
    except ImportError:
        tried.append("rerun_cli package (not importable)")
    exe = Path(sys.executable).parent / "rerun"
    tried.append(str(exe))
    if exe.is_file():
        return exe
    which = shutil.which("rerun")
    if which:
        return Path(which)
    raise RerunNotFound(f"rerun executable not found (tried {', '.join(tried)} and PATH)")


def verify_rrd(path: str | Path, *, check_footers: bool = True, timeout_s: float = 120.0) -> tuple[bool, str]:
    """Run ``rerun rrd verify`` on ``path`` with analytics off.

    ``check_footers=False`` accepts a file whose writer died before closing it
    (no RRD footer). Returns (exit code == 0, combined stdout+stderr).
    """
    path = Path(path)
    if not path.is_file():
        return False, f"{path}: no such file"
    cmd = [str(find_rerun_executable()), "rrd", "verify", f"--check-footers={'true' if check_footers else 'false'}",
           str(path)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s,
                          env={**os.environ, **NO_ANALYTICS_ENV})
    return proc.returncode == 0, (proc.stdout + proc.stderr).strip()


def merge_rrd(inputs: list[str | Path], output: str | Path) -> Path:
    """Several recordings (e.g. the runs of one suite) as ONE recording in ``output``, with one layout that
    has a tab per run. The data of every recording store of every input is copied (their own layouts are
    not: each knows only its run); app and recording id are the first input's. Written beside ``output``
    and renamed into place. Raises OSError naming the file that cannot be read."""
    inputs = [Path(p) for p in inputs]
    output = Path(output)
    if not inputs:
        raise ValueError("merge_rrd: no input recordings")
    try:
        first = RrdReader(str(inputs[0])).recordings()
    except Exception as err:  # rerun raises plain ValueError/OSError/RuntimeError for unreadable files
        raise OSError(f"{inputs[0]}: not a readable Rerun recording: {err}") from err
    app_id, rid = (first[0].application_id, first[0].recording_id) if first else ("heliturn", None)
    output.parent.mkdir(parents=True, exist_ok=True)
    tmp = output.with_name(f".{output.name}.{os.getpid()}.tmp")
    try:
        with Recorder.open(app_id=app_id, recording_id=rid, save_path=tmp) as rec:
            for path in inputs:
                try:
                    rec.include_rrd([path])
                except Exception as err:
                    raise OSError(f"{path}: not a readable Rerun recording: {err}") from err
        os.replace(tmp, output)
    finally:
        tmp.unlink(missing_ok=True)
    return output


def _finite_rows(t: np.ndarray, *values: np.ndarray) -> np.ndarray:
    mask = np.isfinite(t)
    for v in values:
        # columns spelled out, not -1: a run interrupted in its first step has no rows, and numpy cannot infer
        # -1 from a size-0 array
        mask &= np.all(np.isfinite(v.reshape(v.shape[0], math.prod(v.shape[1:]))), axis=1)
    return mask


def _markdown_table(title: str, items: dict[str, Any]) -> str:
    lines = [f"# {title}", "", "| key | value |", "|---|---|"]
    for k, v in items.items():
        if isinstance(v, float):
            v = f"{v:.6g}"
        elif isinstance(v, np.ndarray):
            v = f"array{v.shape}" if v.size > 8 else np.array2string(v, precision=4)
        lines.append(f"| {k} | {v} |")
    return "\n".join(lines)


def _unwrap_deg(deg: np.ndarray) -> np.ndarray:
    out = np.array(deg, dtype=float)
    ok = np.isfinite(out)
    out[ok] = np.degrees(np.unwrap(np.radians(out[ok])))
    return out


class Recorder:
    """A heliturn Rerun recording: an ``.rrd`` file and/or a live viewer, or nothing (no-op).

    Use :meth:`open`; ``close()`` (or leaving a ``with`` block) flushes and writes the RRD footer.
    """

    def __init__(self, stream: rr.RecordingStream | None, recording_id: str, app_id: str,
                 save_path: Path | None, grpc_url: str | None):
        self._rec = stream
        self.recording_id = recording_id
        self.app_id = app_id
        self.save_path = save_path
        self.grpc_url = grpc_url
        self._entities: dict[str, None] = {}  # every entity path logged, in order, for the blueprint sent on close
        self._blueprint_stale = False
        self._tmp_path: Path | None = None  # the file sink writes here; close() renames it to save_path

    # -- lifecycle -------------------------------------------------------------
    @classmethod
    def open(cls, app_id: str = "heliturn", recording_id: str | None = None, save_path: str | Path | None = None,
             connect: bool | str = False, spawn: bool = False) -> "Recorder":
        """Open a recording.

        Parameters
        ----------
        app_id, recording_id
            Recorders with equal app_id and recording_id form one recording. ``None`` -> a new uuid4.
        save_path
            ``.rrd`` file to write, incrementally, to ``.NAME.*.tmp`` beside it; :meth:`close` renames it
            over ``save_path`` (a kill never destroys a previous recording).
        connect
            True: stream to a viewer at ``rerun+http://127.0.0.1:9876/proxy``; a string: that gRPC URL.
        spawn
            Start a local viewer (analytics off) on the connect URL's port and stream to it;
            raises :class:`ViewerUnavailable` (after ~6 s) when the viewer cannot start.

        A connect URL with no viewer behind it is not an error: rerun buffers and retries, the file
        sink is written regardless; but ``open()`` may then block ~5 s (rerun's first connection
        attempt) and ``close()`` ~5 s more (its last attempt). Logging calls do not block.

        With no sink requested the Recorder is a no-op: every method returns at once.
        """
        rid = str(recording_id) if recording_id is not None else uuid.uuid4().hex
        url = connect if isinstance(connect, str) else (DEFAULT_GRPC_URL if (connect or spawn) else None)
        path = Path(save_path) if save_path is not None else None
        if path is None and url is None:
            return cls(None, rid, app_id, None, None)
        if spawn:
            _spawn_viewer(url)
        stream = rr.RecordingStream(app_id, recording_id=rid)
        sinks: list[Any] = []
        tmp = None
        if path is not None:
            check_output_path(path, what="recording")
            fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
            os.close(fd)
            tmp = Path(tmp_name)
            sinks.append(rr.FileSink(str(tmp)))
        if url is not None:
            sinks.append(rr.GrpcSink(url))
        stream.set_sinks(*sinks)
        rec = cls(stream, rid, app_id, path, url)
        rec._tmp_path = tmp
        stream.log("/", rr.ViewCoordinates.FRD, static=True)
        rec.flush()
        return rec

    @property
    def enabled(self) -> bool:
        return self._rec is not None

    def flush(self) -> None:
        """Push logged data to the sinks. Blocking for file-only recordings; non-blocking with a viewer
        (an unreachable viewer would otherwise stall each call ~6 s)."""
        if self._rec is None:
            return
        try:
            self._rec.flush(timeout_sec=0.0 if self.grpc_url else 30.0)
        except RuntimeError:  # a gRPC sink that cannot connect; the file sink is still written
            pass

    def close(self) -> None:
        """Send the layout of what was logged (:meth:`send_blueprint`), flush and close all sinks (writes the
        RRD footer). Idempotent.

        With an unreachable viewer this waits up to ~5 s for a last connection attempt (rerun's own limit).
        """
        if self._rec is None:
            return
        if self._blueprint_stale:
            self.send_blueprint()
        rec, self._rec = self._rec, None
        try:
            rec.flush(timeout_sec=2.0 if self.grpc_url else 60.0)
        except RuntimeError:
            pass
        rec.disconnect()
        del rec
        # rerun keeps a dropped stream's batcher and sink threads (and their memory) until a sweep, as rr.init
        # does: a run's recording left 3.0 MB behind without it, 1.4 MB with it (measured, 40 in a row). The
        # rest is the stream send_blueprint makes, which rerun 0.46 never frees: pool workers are recycled.
        try:
            rr.bindings.flush_and_cleanup_orphaned_recordings()
        except RuntimeError:  # "Fork detected during flush": a forked worker whose parent has a recording of
            pass  # its own (the demo's) cannot sweep at all in rerun 0.46; its workers' recycling bounds that
        tmp, self._tmp_path = self._tmp_path, None
        if tmp is not None and self.save_path is not None:
            try:
                with open(tmp, "rb+") as fh:
                    os.fsync(fh.fileno())
                os.chmod(tmp, 0o644)
                os.replace(tmp, self.save_path)
            except BaseException:
                tmp.unlink(missing_ok=True)
                raise

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # -- low-level helpers -----------------------------------------------------
    def _log(self, path: str, *args: Any, **kwargs: Any) -> None:
        self._rec.log(path, *args, **kwargs)
        self._entities.setdefault("/" + path.strip("/"), None)
        self._blueprint_stale = True

    def _send(self, path: str, **kwargs: Any) -> None:
        self._rec.send_columns(path, **kwargs)
        self._entities.setdefault("/" + path.strip("/"), None)
        self._blueprint_stale = True

    def _series(self, path: str, timeline: str, t: np.ndarray, y: np.ndarray, *, name: str,
                color: tuple[int, int, int], points: bool = False, sequence: bool = False,
                width: float = 1.5) -> bool:
        t = np.asarray(t, dtype=float)
        y = np.asarray(y, dtype=float)
        ok = _finite_rows(t, y)
        if not ok.any():
            return False
        tc = rr.TimeColumn(timeline, sequence=t[ok].astype(np.int64)) if sequence else rr.TimeColumn(
            timeline, duration=t[ok])
        self._send(path, indexes=[tc], columns=rr.Scalars.columns(scalars=y[ok]))
        style = (rr.SeriesPoints(names=name, colors=[color], marker_sizes=[1.5]) if points
                 else rr.SeriesLines(names=name, colors=[color], widths=[width]))
        self._log(path, style, static=True)
        return True

    def _path(self, path: str, xyz: np.ndarray, color: tuple[int, int, int], label: str) -> None:
        ok = np.all(np.isfinite(xyz), axis=1)
        if ok.sum() >= 2:
            self._log(path, rr.LineStrips3D([xyz[ok]], colors=[color], radii=[0.6], labels=[label]), static=True)

    def _pose(self, path: str, t: np.ndarray, xyz: np.ndarray, euler_deg: np.ndarray,
              color: tuple[int, int, int]) -> None:
        quat = euler_to_quat_xyzw(*np.radians(euler_deg).T)
        ok = _finite_rows(t, xyz, quat)
        if not ok.any():
            return
        self._send(path, indexes=[rr.TimeColumn(SIM_TIME, duration=t[ok])],
                               columns=rr.Transform3D.columns(translation=xyz[ok], quaternion=quat[ok]))
        self._log(f"{path}/fuselage", rr.Boxes3D(half_sizes=[BODY_HALF_SIZES_M], colors=[color], radii=[0.1]),
                      static=True)
        self._log(f"{path}/axes", rr.Arrows3D(vectors=[[10, 0, 0], [0, 5, 0], [0, 0, 5]],
                                                  colors=[(255, 0, 0), (0, 255, 0), (0, 0, 255)], radii=[0.15]),
                      static=True)

    # -- plan --------------------------------------------------------------------
    def log_plan(self, traj: Any, prefix: str = "plan") -> None:
        """A planner.Trajectory: NED path (static), bank [deg], roll rate [deg/s], heading [deg]
        on ``plan_time`` [s, t - t[0]], and a markdown summary of ``traj.metrics()``."""
        if self._rec is None:
            return
        t = traj.t - traj.t[0]
        xyz = np.stack([traj.x, traj.y, traj.z], axis=1)
        self._path(f"{prefix}/path", xyz, COLORS["plan"], "plan")
        self._series(f"{prefix}/bank_deg", PLAN_TIME, t, np.degrees(traj.phi), name="bank [deg]", color=COLORS["plan"])
        self._series(f"{prefix}/roll_rate_deg_s", PLAN_TIME, t, np.degrees(traj.phi_dot), name="roll rate [deg/s]",
                     color=COLORS["plan"])
        self._series(f"{prefix}/heading_deg", PLAN_TIME, t, np.degrees(traj.psi), name="heading [deg]",
                     color=COLORS["plan"])
        self._send(f"{prefix}/position", indexes=[rr.TimeColumn(PLAN_TIME, duration=t)],
                               columns=rr.Points3D.columns(positions=xyz))
        summary = {**traj.metrics(), **{f"meta.{k}": v for k, v in getattr(traj, "meta", {}).items()}}
        self._log(f"{prefix}/summary", rr.TextDocument(_markdown_table(f"plan {prefix}", summary),
                                                           media_type=rr.MediaType.MARKDOWN), static=True)
        self.flush()

    # -- closed-loop run ---------------------------------------------------------
    def log_run(self, result: Any, prefix: str = "runs/run", plan_t0_s: float | None = None) -> None:
        """A harness.types.RunResult on ``sim_time`` [s].

        ``plan_t0_s`` is the sim time of the plan's first node (default ``result.metrics['plan_t0_s']``,
        else the first truth sample). Keys of ``truth``/``estimate``/``sensors`` are matched by name
        (see RUN_QUANTITIES, SENSOR_QUANTITIES); unknown keys go under ``<prefix>/other``.
        """
        if self._rec is None:
            return
        truth = {k: np.asarray(v, dtype=float) for k, v in (result.truth or {}).items()}
        est = {k: np.asarray(v, dtype=float) for k, v in (result.estimate or {}).items()}
        sens = {k: np.asarray(v, dtype=float) for k, v in (result.sensors or {}).items()}
        t_truth = truth.get("t_s")
        if plan_t0_s is None:
            t_first = t_truth[0] if t_truth is not None and t_truth.size else 0.0
            plan_t0_s = float((result.metrics or {}).get("plan_t0_s", t_first))

        plan = result.plan
        if plan is not None:
            tp = plan.t - plan.t[0] + plan_t0_s
            self._path(f"{prefix}/path/plan", np.stack([plan.x, plan.y, plan.z], axis=1), COLORS["plan"], "plan")
            for group, y in (("bank_deg", np.degrees(plan.phi)), ("roll_rate_deg_s", np.degrees(plan.phi_dot)),
                             ("heading_deg", np.degrees(plan.psi)), ("airspeed_kt", plan.v / KT_TO_MPS)):
                self._series(f"{prefix}/series/{group}/plan", SIM_TIME, tp, y, name="plan", color=COLORS["plan"])

        t_fix = _first_fix_s(sens)
        for source, data in (("truth", truth), ("estimate", est)):
            t = data.get("t_s")
            if t is None:
                continue
            if all(k in data for k in POSITION_KEYS):
                xyz = np.stack([data[k] for k in POSITION_KEYS], axis=1)
                if source == "estimate" and t_fix is not None:
                    # The filter has no position before its first GNSS fix (it holds the origin): not drawn in 3-D.
                    xyz = np.where((t >= t_fix - 1e-9)[:, None], xyz, np.nan)
                self._path(f"{prefix}/path/{source}", xyz, COLORS[source], source)
                if all(k in data for k in EULER_KEYS):
                    self._pose(f"{prefix}/{source}/body", t, xyz, np.stack([data[k] for k in EULER_KEYS], axis=1),
                               COLORS[source])
            for key, y in data.items():
                if key == "t_s" or key in POSITION_KEYS or y.shape != t.shape:
                    continue
                if key in RUN_QUANTITIES:
                    group, override = RUN_QUANTITIES[key]
                    src = override or source
                    if group == "heading_deg":
                        y = _unwrap_deg(y)
                    self._series(f"{prefix}/series/{group}/{src}", SIM_TIME, t, y, name=src, color=COLORS[src])
                else:
                    self._series(f"{prefix}/other/{key}/{source}", SIM_TIME, t, y, name=f"{source} {key}",
                                 color=COLORS[source])

        self._log_sensors(prefix, sens)
        self._log_link_stats(prefix, result.link_stats or {}, t_truth)
        status = getattr(result.status, "value", str(result.status))
        t_end = float(np.nanmax(t_truth)) if t_truth is not None and t_truth.size else 0.0
        self._rec.set_time(SIM_TIME, duration=t_end)
        self._log(f"{prefix}/status", rr.TextLog(f"{status}: {result.message}",
                                                     level="INFO" if status == "completed" else "ERROR"))
        self._rec.reset_time()
        doc = {"status": status, "message": result.message, "seed": result.seed, "plan_t0_s": plan_t0_s,
               **{str(k): v for k, v in (result.metrics or {}).items()},
               **{f"file.{k}": v for k, v in (result.files or {}).items()}}
        self._log(f"{prefix}/metrics", rr.TextDocument(_markdown_table(f"run {prefix}", doc),
                                                           media_type=rr.MediaType.MARKDOWN), static=True)
        self.flush()

    def _log_sensors(self, prefix: str, sens: dict[str, np.ndarray]) -> None:
        t = sens.get("t_s")
        if t is None:
            return
        if all(f"gps_{a}_m" in sens for a in "xyz"):
            xyz = np.stack([sens[f"gps_{a}_m"] for a in "xyz"], axis=1)
            ok = np.all(np.isfinite(xyz), axis=1)
            if ok.any():
                self._log(f"{prefix}/gps_fixes", rr.Points3D(xyz[ok], colors=[COLORS["sensor"]], radii=[0.8]),
                              static=True)
        for key, y in sens.items():
            if key == "t_s" or y.shape != t.shape:
                continue
            m = _AXIS_KEY.match(key)
            if key in SENSOR_QUANTITIES:
                group = SENSOR_QUANTITIES[key]
                self._series(f"{prefix}/series/{group}/sensor", SIM_TIME, t, y, name=f"sensor {key}",
                             color=COLORS["sensor"], points=True)
            elif m:
                self._series(f"{prefix}/sensors/{m['name']}_{m['unit']}/{m['axis']}", SIM_TIME, t, y, name=key,
                             color={"x": (230, 60, 60), "y": (60, 200, 60), "z": (60, 100, 240)}[m["axis"]],
                             points=True)
            else:
                self._series(f"{prefix}/sensors/{key}", SIM_TIME, t, y, name=key, color=COLORS["sensor"], points=True)

    def _log_link_stats(self, prefix: str, stats: dict[str, Any], t_truth: np.ndarray | None) -> None:
        t_link = np.asarray(stats["t_s"], dtype=float) if "t_s" in stats else t_truth
        scalars_left: dict[str, Any] = {}
        for key, value in stats.items():
            if key == "t_s":
                continue
            arr = np.asarray(value) if isinstance(value, (list, tuple, np.ndarray)) else None
            if (arr is not None and arr.ndim == 1 and t_link is not None and arr.shape == t_link.shape
                    and np.issubdtype(arr.dtype, np.number)):
                self._series(f"{prefix}/link/{key}", SIM_TIME, t_link, arr.astype(float), name=key,
                             color=COLORS["sensor"])
            else:
                scalars_left[key] = value
        if scalars_left:
            self._log(f"{prefix}/link_stats", rr.TextDocument(_markdown_table(f"link {prefix}", scalars_left),
                                                                  media_type=rr.MediaType.MARKDOWN), static=True)

    # -- demonstrations ------------------------------------------------------------
    def log_demonstrations(self, raw: Sequence[Any], processed: Sequence[Any], prefix: str = "demos",
                           aligned: Sequence[Any] | None = None) -> None:
        """Figure 3.2 parts I-III on ``demo_time`` [s].

        I ``<prefix>/raw/<i>``: raw paths (NED, static) and bank [deg] with t - t[0].
        II ``<prefix>/processed/<i>``: the same for the smoothed/post-processed turns.
        III ``<prefix>/aligned/<i>``: bank [deg] of ``aligned`` if given, else of ``processed``
        shifted so every |bank| peak falls at the latest peak time among them.
        """
        if self._rec is None:
            return
        n_colors = max(len(raw), len(processed), 1)

        def color(i: int) -> tuple[int, int, int]:
            h = i / n_colors
            return tuple(int(255 * (0.5 + 0.5 * math.cos(2 * math.pi * (h + s)))) for s in (0.0, 1 / 3, 2 / 3))

        for part, trajs in (("raw", raw), ("processed", processed)):
            for i, tr in enumerate(trajs):
                self._path(f"{prefix}/{part}/{i}/path", np.stack([tr.x, tr.y, tr.z], axis=1), color(i), f"{part} {i}")
                self._series(f"{prefix}/{part}/{i}/bank_deg", DEMO_TIME, tr.t - tr.t[0], np.degrees(tr.phi),
                             name=f"{part} {i}", color=color(i))
        if aligned is None:
            peaks = [float(tr.t[np.argmax(np.abs(tr.phi))] - tr.t[0]) for tr in processed]
            ref = max(peaks, default=0.0)
            shifted = [(tr.t - tr.t[0] + (ref - pk), tr.phi) for tr, pk in zip(processed, peaks)]
        else:
            shifted = [(tr.t - tr.t[0], tr.phi) for tr in aligned]
        for i, (t, phi) in enumerate(shifted):
            self._series(f"{prefix}/aligned/{i}/bank_deg", DEMO_TIME, t, np.degrees(phi), name=f"aligned {i}",
                         color=color(i))
        self.flush()

    # -- tuning ------------------------------------------------------------------
    def log_tuning_history(self, history: Sequence[dict[str, Any]], prefix: str = "tuning",
                           target_upsilon_deg_s: float | None = None) -> None:
        """Tuner iterations on the ``iteration`` sequence timeline (``entry['iteration']`` or the list index).

        Reads the rows of ``tuning.tuners`` (wt, ws or w_t, w_s or ``weights`` with .w_t/.w_s; g_deg_s =
        target - matched upsilon; upsilon_planned_deg_s, upsilon_flown_deg_s,
        upsilon_target_deg_s / target_upsilon_deg_s (or the ``target_upsilon_deg_s`` argument); other
        numeric keys go to ``<prefix>/other/<key>``. log10_ratio = log10(w_t / w_s).
        """
        if self._rec is None or not history:
            return
        it = np.array([h.get("iteration", i) for i, h in enumerate(history)], dtype=float)

        def col(*keys: str) -> np.ndarray:
            out = np.full(len(history), np.nan)
            for i, h in enumerate(history):
                for k in keys:
                    v = h.get(k)
                    if v is None and k in ("w_t", "w_s") and h.get("weights") is not None:
                        v = getattr(h["weights"], k, None)
                    if isinstance(v, (int, float, np.floating, np.integer)) and not isinstance(v, bool):
                        out[i] = float(v)
                        break
            return out

        w_t, w_s = col("w_t", "wt"), col("w_s", "ws")
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.log10(w_t / w_s)
        target = col("upsilon_target_deg_s", "target_upsilon_deg_s")
        if target_upsilon_deg_s is not None:
            target = np.where(np.isfinite(target), target, target_upsilon_deg_s)
        for name, y, c in (("w_t", w_t, COLORS["plan"]), ("w_s", w_s, COLORS["estimate"]),
                           ("log10_ratio", ratio, COLORS["command"]), ("g_deg_s", col("g_deg_s"), COLORS["truth"]),
                           ("upsilon_deg_s/planned", col("upsilon_planned_deg_s"), COLORS["plan"]),
                           ("upsilon_deg_s/flown", col("upsilon_flown_deg_s"), COLORS["truth"]),
                           ("upsilon_deg_s/target", target, COLORS["target"])):
            self._series(f"{prefix}/{name}", ITERATION, it, y, name=name, color=c, sequence=True)
        # upsilon_deg_s is the one of planned/flown the tuner matched; log10_ratio is recomputed from w_t, w_s
        known = {"iteration", "w_t", "wt", "w_s", "ws", "weights", "g_deg_s", "upsilon_planned_deg_s",
                 "upsilon_flown_deg_s", "upsilon_target_deg_s", "target_upsilon_deg_s", "upsilon_deg_s", "log10_ratio"}
        extra = sorted({k for h in history for k, v in h.items() if k not in known
                        and isinstance(v, (int, float, np.floating, np.integer)) and not isinstance(v, bool)})
        for k in extra:
            self._series(f"{prefix}/other/{k}", ITERATION, it, col(k), name=k, color=COLORS["sensor"], sequence=True)
        self.flush()

    # -- extraction ----------------------------------------------------------------
    def log_extraction(self, records: Sequence[Any], rows: Sequence[dict[str, Any]],
                       prefix: str = "extract") -> None:
        """Each flight log whole on ``flight_time`` [s, the record's own t], with every candidate turn's window.

        ``records``: tuning.record.FlightRecord, one per flight (t [s], phi/psi [rad], vn/ve [m/s], x/y/z [m],
        ``source``). ``rows``: one dict per candidate (``source`` of its record, ``t_start_s``, ``t_end_s``,
        ``heading_change_deg``, ``peak_bank_deg``, ``mean_speed_kt``, ``kept``, ``reason``).
        Under ``<prefix>/<flight>``: ``{bank_deg,heading_deg,speed_kt}/log`` (the whole log) and ``/c<j>``
        (candidate j's window: green kept, red rejected), ``verdict`` (+1 inside a kept window, -1 inside a
        rejected one, 0 outside), ``verdicts`` (a text log entry at each window's start: verdict and reason),
        ``candidates`` (a table of them all), ``path/log`` and ``path/c<j>`` (NED, static).
        """
        if self._rec is None or not records:
            return
        names: dict[str, int] = {}
        for rec in records:
            name = re.sub(r"[^A-Za-z0-9_-]+", "_", Path(str(rec.source)).name or "flight").strip("_") or "flight"
            names[name] = names.get(name, 0) + 1
            if names[name] > 1:
                name = f"{name}_{names[name]}"
            mine = [r for r in rows if str(r.get("source")) == str(rec.source)]
            if not mine:  # a row may name the log file while the record names it differently
                mine = [r for r in rows if Path(str(r.get("source"))).name == Path(str(rec.source)).name]
            self._log_flight(f"{prefix}/{name}", rec, mine)
        self.flush()

    def _log_flight(self, f: str, rec: Any, rows: Sequence[dict[str, Any]]) -> None:
        t = np.asarray(rec.t, dtype=float)
        series = {"bank_deg": np.degrees(np.asarray(rec.phi, dtype=float)),
                  "heading_deg": np.degrees(np.asarray(rec.psi, dtype=float)),  # unwrapped, as the record is
                  "speed_kt": np.hypot(np.asarray(rec.vn, dtype=float), np.asarray(rec.ve, dtype=float)) / KT_TO_MPS}
        xyz = np.stack([np.asarray(a, dtype=float) for a in (rec.x, rec.y, rec.z)], axis=1)
        for key, y in series.items():
            self._series(f"{f}/{key}/log", FLIGHT_TIME, t, y, name="log", color=COLORS["sensor"])
        self._path(f"{f}/path/log", xyz, COLORS["sensor"], "log")
        verdict = np.zeros_like(t)
        table = ["# candidate turns", "", f"`{rec.source}`", "",
                 "| # | t start s | t end s | heading change deg | peak bank deg | speed kt | verdict | reason |",
                 "|---|---|---|---|---|---|---|---|"]
        for j, row in enumerate(sorted(rows, key=lambda r: float(r["t_start_s"]))):
            t0, t1, kept = float(row["t_start_s"]), float(row["t_end_s"]), bool(row["kept"])
            color = COLORS["truth"] if kept else COLORS["target"]
            word = "kept" if kept else "rejected"
            w = (t >= t0) & (t <= t1)
            verdict[w] = 1.0 if kept else -1.0
            for key, y in series.items():
                self._series(f"{f}/{key}/c{j}", FLIGHT_TIME, t[w], y[w], name=f"#{j} {word}", color=color,
                             width=4.0)
            if w.sum() >= 2:
                self._log(f"{f}/path/c{j}", rr.LineStrips3D([xyz[w]], colors=[color], radii=[1.5],
                                                            labels=[f"#{j} {word}"]), static=True)
            hc, bank, kt = (float(row.get(k, math.nan)) for k in ("heading_change_deg", "peak_bank_deg",
                                                                   "mean_speed_kt"))
            reason = str(row.get("reason") or "")
            self._rec.set_time(FLIGHT_TIME, duration=t0)
            self._log(f"{f}/verdicts", rr.TextLog(
                f"#{j} {t0:.1f}-{t1:.1f} s: {word} ({reason}); heading change {hc:+.0f} deg, "
                f"peak bank {bank:.0f} deg, {kt:.0f} kt", level="INFO" if kept else "WARN"))
            self._rec.reset_time()
            table.append(f"| {j} | {t0:.1f} | {t1:.1f} | {hc:+.1f} | {bank:.1f} | {kt:.1f} | {word} | {reason} |")
        self._series(f"{f}/verdict", FLIGHT_TIME, t, verdict, name="+1 kept, -1 rejected", color=COLORS["command"])
        self._log(f"{f}/candidates", rr.TextDocument("\n".join(table), media_type=rr.MediaType.MARKDOWN),
                  static=True)

    # -- blueprint ---------------------------------------------------------------
    def send_blueprint(self) -> None:
        """Send the layout of everything logged so far (:func:`blueprint_for`); ``close()`` calls it.

        The layout is a function of the logged entity paths, so it is sent last: a layout sent before
        the data would have to guess the run names. A live viewer shows rerun's automatic layout until then.
        """
        if self._rec is None:
            return
        bp = blueprint_for(self._entities)
        if bp is not None:
            self._rec.send_blueprint(bp)
        self._blueprint_stale = False
        self.flush()

    def include_rrd(self, paths: Iterable[str | Path]) -> None:
        """Copy the recording data (not the layouts) of other ``.rrd`` files into this recording, so that
        its one layout covers them too (e.g. the demo's validation runs, flown in worker processes)."""
        if self._rec is None:
            return
        for path in paths:
            reader = RrdReader(str(path))
            for store in reader.recordings():
                for chunk in reader.stream(store=store):
                    rr.send_chunks(chunk, recording=self._rec)
                    if not chunk.is_empty:
                        self._entities.setdefault(chunk.entity_path, None)
        self._blueprint_stale = True
        self.flush()


# -- blueprint from the logged entity paths -------------------------------------------------------------
class _Entities:
    """Logged entity paths (in logging order), with every ancestor of each, for O(1) checks of ``+ path`` and
    ``+ path/**`` rules."""

    def __init__(self, paths: Iterable[str]):
        self.paths = dict.fromkeys("/" + p.strip("/") for p in paths)
        self.subtrees: set[str] = set()
        for p in self.paths:
            parts = p.strip("/").split("/")
            self.subtrees.update("/" + "/".join(parts[:i]) for i in range(1, len(parts) + 1))
        self.subtrees.add("/")

    def has(self, rule: str) -> bool:
        path = rule.removeprefix("+ ").strip()
        if path.endswith("/**"):
            return path[:-3] in self.subtrees or (path == "/**" and bool(self.paths))
        return path in self.paths

    def rules(self, *rules: str) -> list[str]:
        return [r for r in rules if self.has(r)]

    def prefixes(self, pattern: str) -> list[str]:
        """Distinct first groups of ``pattern`` (a regex on the full path), in the order first logged."""
        rx = re.compile(pattern)
        return list(dict.fromkeys(m.group(1) for p in self.paths if (m := rx.match(p))))


def _series_view(ents: _Entities, name: str, *rules: str) -> Any | None:
    kept = ents.rules(*rules)
    # the whole timeline on the x axis: the viewer's own default is ~1 min about the time cursor (seen in
    # rrd-screenshot of a 270 s log), which hides most of a flight log
    whole = rrb.TimeAxis(view_range=rrb.TimeRange(start=rrb.TimeRangeBoundary.infinite(),
                                                  end=rrb.TimeRangeBoundary.infinite()))
    return rrb.TimeSeriesView(name=name, origin="/", contents=kept, axis_x=whole) if kept else None


def _space_view(ents: _Entities, name: str, *rules: str) -> Any | None:
    kept = ents.rules(*rules)
    return rrb.Spatial3DView(name=name, origin="/", contents=kept) if kept else None


def _doc_view(ents: _Entities, name: str, path: str) -> Any | None:
    return rrb.TextDocumentView(name=name, origin=path) if path in ents.paths else None


def _log_view(ents: _Entities, name: str, path: str) -> Any | None:
    return rrb.TextLogView(name=name, origin="/", contents=[f"+ {path}"]) if path in ents.paths else None


def _present(*views: Any | None) -> list[Any]:
    return [v for v in views if v is not None]


def _plan_tab(ents: _Entities, p: str) -> Any:
    series = [_series_view(ents, q, f"+ {p}/{q}") for q in ("bank_deg", "roll_rate_deg_s", "heading_deg")]
    return rrb.Horizontal(*_present(
        _space_view(ents, "plan path (NED)", f"+ {p}/path", f"+ {p}/position"),
        rrb.Vertical(*_present(*series, _doc_view(ents, "plan summary", f"{p}/summary")))),
        column_shares=[2, 1], name=p.strip("/"))


def _run_tab(ents: _Entities, p: str) -> Any:
    series = _present(*(_series_view(ents, g, f"+ {p}/series/{g}/**") for g in GROUP_ORDER))
    space = _space_view(ents, "paths (NED)", f"+ {p}/path/**", f"+ {p}/truth/**", f"+ {p}/estimate/**",
                        f"+ {p}/gps_fixes")
    details = _present(
        _doc_view(ents, "metrics", f"{p}/metrics"), _log_view(ents, "status", f"{p}/status"),
        _series_view(ents, "sensors", f"+ {p}/sensors/**"), _series_view(ents, "link", f"+ {p}/link/**"),
        _doc_view(ents, "link stats", f"{p}/link_stats"), _series_view(ents, "other", f"+ {p}/other/**"))
    left = _present(space, rrb.Tabs(*details) if details else None)
    return rrb.Horizontal(rrb.Vertical(*left, row_shares=[3, 2] if len(left) == 2 else None),
                          *([rrb.Grid(*series, grid_columns=2)] if series else []),
                          name=p.rsplit("/", 1)[-1])


def _demo_tab(ents: _Entities, p: str) -> Any:
    parts = []
    for part, title in (("raw", "I raw"), ("processed", "II smoothed"), ("aligned", "III time-aligned")):
        bank = _series_view(ents, f"{title}: bank [deg]", f"+ {p}/{part}/**")
        space = _space_view(ents, f"{title}: paths (NED)", f"+ {p}/{part}/**") \
            if any(e.startswith(f"{p}/{part}/") and e.endswith("/path") for e in ents.paths) else None
        views = _present(space, bank)
        if views:
            parts.append(rrb.Horizontal(*views, name=title))
    return rrb.Tabs(*parts, name="demonstrations" if p == "/demos" else p.strip("/"))


def _tuning_tab(ents: _Entities, p: str) -> Any:
    views = _present(
        _series_view(ents, "weights", f"+ {p}/w_t", f"+ {p}/w_s"),
        _series_view(ents, "log10(w_t/w_s)", f"+ {p}/log10_ratio"),
        _series_view(ents, "upsilon [deg/s]: planned, flown, target", f"+ {p}/upsilon_deg_s/**"),
        _series_view(ents, "g = target - upsilon [deg/s]", f"+ {p}/g_deg_s"),
        _series_view(ents, "other", f"+ {p}/other/**"))
    return rrb.Grid(*views, grid_columns=2, name=p.strip("/"))


def _extraction_tab(ents: _Entities, p: str) -> Any:
    series = _present(
        _series_view(ents, "bank [deg]: log and candidate windows", f"+ {p}/bank_deg/**"),
        _series_view(ents, "heading [deg, unwrapped]", f"+ {p}/heading_deg/**"),
        _series_view(ents, "ground speed [kt]", f"+ {p}/speed_kt/**"),
        _series_view(ents, "candidates: +1 kept, -1 rejected", f"+ {p}/verdict"))
    side = _present(_space_view(ents, "flight path (NED)", f"+ {p}/path/**"),
                    _log_view(ents, "verdicts", f"{p}/verdicts"),
                    _doc_view(ents, "candidates", f"{p}/candidates"))
    return rrb.Horizontal(rrb.Vertical(*series), *([rrb.Vertical(*side)] if side else []),
                          column_shares=[3, 2] if side else None, name=p.strip("/"))


# (kind, regex whose group 1 is the prefix, tab builder, timeline of its series), in tab order.
_KINDS: tuple[tuple[str, str, Any, str], ...] = (
    ("plan", r"^(/.+)/summary$", _plan_tab, PLAN_TIME),
    ("extraction", r"^(/.+)/bank_deg/log$", _extraction_tab, FLIGHT_TIME),
    ("demonstrations", r"^(/.+)/(?:raw|processed|aligned)/\d+/bank_deg$", _demo_tab, DEMO_TIME),
    ("tuning", r"^(/.+)/(?:w_t|w_s|log10_ratio|g_deg_s|upsilon_deg_s/(?:planned|flown|target))$", _tuning_tab,
     ITERATION),
    ("run", r"^(/.+)/metrics$", _run_tab, SIM_TIME),
)


def blueprint_for(entity_paths: Iterable[str]) -> Any | None:
    """The layout of a heliturn recording, from the entity paths it holds (``None`` when nothing is shown).

    One tab per plan, extracted flight, demonstration set, tuning history and run (a merged recording has
    one tab per run), found by the entity layout of the module docstring; a view is made only for rules
    that match a logged entity. The time panel opens on the first tab's timeline; a tab whose series are
    on another timeline says which in its name (rerun has one active timeline for all views).
    """
    ents = _Entities(entity_paths)
    tabs: list[tuple[Any, str]] = []
    for _kind, pattern, build, timeline in _KINDS:
        for p in ents.prefixes(pattern):
            tabs.append((build(ents, p), timeline))
    if not tabs:
        return None
    first_timeline = tabs[0][1]
    for tab, timeline in tabs:
        if timeline != first_timeline:
            tab.name = f"{tab.name} [timeline {timeline}]"
    root = tabs[0][0] if len(tabs) == 1 else rrb.Tabs(*(t for t, _ in tabs), name="heliturn")
    return rrb.Blueprint(root, rrb.TimePanel(state="collapsed", timeline=first_timeline), collapse_panels=True)


def check_viewer(connect: bool | str, timeout_s: float = 2.0) -> None:
    """Fail fast when no viewer listens at ``--connect``'s address (True: :data:`DEFAULT_GRPC_URL`).

    rerun itself retries a missing viewer in the background and logs from Rust,
    so a run with nobody watching would end "successfully" after ~16 s; a
    command that was asked to stream checks first, with one TCP connect.
    Raises :class:`ViewerUnavailable` naming the address.
    """
    if not connect:
        return
    import urllib.parse

    url = connect if isinstance(connect, str) else DEFAULT_GRPC_URL
    parts = urllib.parse.urlsplit(url.removeprefix("rerun+"))
    try:
        host, port = parts.hostname, parts.port or 9876
    except ValueError:  # a port that is not a number
        host = None
    if parts.scheme not in ("http", "https") or not host:
        raise ViewerUnavailable(f"--connect {url!r}: expected a Rerun gRPC URL like {DEFAULT_GRPC_URL}")
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            pass
    except OSError as exc:
        why = exc.strerror or type(exc).__name__
        raise ViewerUnavailable(f"no Rerun viewer at {url} ({why}): start one with `rerun`, "
                                "or write a file with --save and open it later") from None


def _spawn_viewer(url: str | None) -> None:
    """Start a detached native viewer listening on ``url``'s port, with analytics off (CI=1).

    Raises :class:`ViewerUnavailable` when nothing listens on the port afterwards (rerun's spawn
    itself waits up to ~6 s for the viewer and only warns).
    """
    port = 9876
    m = re.search(r":(\d+)/", url or "")
    if m:
        port = int(m.group(1))
    import rerun_bindings  # rerun's own spawn (0.41-0.46); its public rr.spawn() cannot pass an environment

    rerun_bindings.spawn(port=port, executable_path=str(find_rerun_executable()),
                         extra_env=[("RERUN_APP_ONLY", "true"), *NO_ANALYTICS_ENV.items()])
    with socket.socket() as s:
        s.settimeout(1.0)
        if s.connect_ex(("127.0.0.1", port)) != 0:
            raise ViewerUnavailable(f"spawned rerun viewer is not listening on 127.0.0.1:{port} "
                                    "(no display/GPU? use save_path= and open the .rrd later)")


@dataclass
class EntityInfo:
    """What an ``.rrd`` holds at one entity path: component columns (``Scalars:scalars``) and timelines."""

    components: set[str] = field(default_factory=set)
    timelines: set[str] = field(default_factory=set)


@dataclass
class ViewInfo:
    """One view of a blueprint as stored in an ``.rrd``."""

    name: str
    class_identifier: str  # "TimeSeries", "3D", "TextDocument", "TextLog", ...
    origin: str
    queries: list[str]  # entity-path filter rules, ``$origin`` substituted


_CHUNK_CONTROL_COLUMNS = {"rerun.controls.RowId"}


def read_recording(rrd_path: str | Path) -> dict[str, EntityInfo]:
    """Every entity of every recording store in ``rrd_path``, read with rerun's own reader.

    A file without a footer (its writer died) is read up to its last complete message.
    """
    reader = RrdReader(str(rrd_path))
    out: dict[str, EntityInfo] = {}
    for store in reader.recordings():
        for chunk in reader.stream(store=store):
            if chunk.is_empty:
                continue
            info = out.setdefault(chunk.entity_path, EntityInfo())
            timelines = set(chunk.timeline_names)
            info.timelines |= timelines
            info.components |= {n for n in chunk.to_record_batch().schema.names
                                if n not in _CHUNK_CONTROL_COLUMNS and n not in timelines}
    return out


def iter_entity_paths(rrd_path: str | Path) -> Iterable[str]:
    """Entity paths in an ``.rrd`` (via rerun's RrdReader); for tests and debugging."""
    return list(read_recording(rrd_path))


def read_blueprint(rrd_path: str | Path) -> tuple[list[ViewInfo], str | None]:
    """The views of the last blueprint stored in ``rrd_path`` and its time panel's timeline (or None)."""
    reader = RrdReader(str(rrd_path))
    stores = reader.blueprints()
    if not stores:
        return [], None
    views: dict[str, dict[str, Any]] = {}
    timeline = None

    def last(batch: Any, column: str) -> Any:
        if column not in batch.schema.names:
            return None
        vals = [v for v in batch.column(column).to_pylist() if v is not None]
        if not vals:
            return None
        v = vals[-1]
        return v[0] if isinstance(v, list) and len(v) == 1 and not column.endswith(":query") else v

    for chunk in reader.stream(store=stores[-1]):
        batch = chunk.to_record_batch()
        path = chunk.entity_path
        if path.startswith("/view/"):
            vid, _, sub = path[len("/view/"):].partition("/")
            v = views.setdefault(vid, {})
            if sub == "ViewContents":
                v["queries"] = last(batch, "ViewContents:query")
            elif not sub:
                v["class"] = last(batch, "ViewBlueprint:class_identifier")
                v["name"] = last(batch, "ViewBlueprint:display_name") or ""
                v["origin"] = last(batch, "ViewBlueprint:space_origin") or "/"
        elif path == "/time_panel":
            timeline = last(batch, "TimePanelBlueprint:timeline") or timeline
    out = []
    for v in views.values():
        origin = v.get("origin", "/")
        queries = v.get("queries") or ["$origin/**"]
        out.append(ViewInfo(v.get("name", ""), v.get("class", ""), origin,
                            [q.replace("$origin", origin.rstrip("/") or "") for q in queries]))
    return out, timeline


# What each view class draws: an entity it matches must carry one of these components.
VIEW_COMPONENTS = {
    "TimeSeries": ("Scalars:scalars",),
    "3D": ("LineStrips3D:strips", "Points3D:positions", "Boxes3D:half_sizes", "Arrows3D:vectors",
           "Transform3D:translation"),
    "TextDocument": ("TextDocument:text",),
    "TextLog": ("TextLog:text",),
}


def _rule_matches(rule: str, entity: str) -> bool:
    path = rule.removeprefix("+ ").strip()
    if path.endswith("/**"):
        base = path[:-3] or "/"
        return base == "/" or entity == base or entity.startswith(base + "/")
    return entity == path


def blueprint_mismatches(rrd_path: str | Path) -> list[str]:
    """What in the stored layout would show nothing: no blueprint, a view class heliturn does not check,
    or a view rule that matches no logged entity carrying something the view draws. Empty = every view
    of the layout shows data (on some timeline: see :func:`read_blueprint` for the active one)."""
    views, _timeline = read_blueprint(rrd_path)
    if not views:
        return [f"{rrd_path}: no blueprint"]
    ents = read_recording(rrd_path)
    problems = []
    for v in views:
        wanted = VIEW_COMPONENTS.get(v.class_identifier)
        if wanted is None:
            problems.append(f"view {v.name!r}: class {v.class_identifier!r} not checked")
            continue
        for rule in v.queries:
            if rule.startswith("-"):
                continue
            if not any(_rule_matches(rule, e) and any(c in info.components for c in wanted)
                       for e, info in ents.items()):
                problems.append(f"view {v.name!r} ({v.class_identifier}): {rule!r} matches no entity with "
                                f"{' or '.join(wanted)}")
    return problems
