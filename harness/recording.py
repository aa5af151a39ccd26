"""Rerun adapter: the only heliturn module that imports ``rerun`` (pinned to rerun-sdk 0.41).

Everything is logged in the run's NED frame (x north, y east, z down, metres);
the world root ``/`` carries ``rr.ViewCoordinates.FRD`` (X forward = north,
Y right = east, Z down), so the 3D view shows north/east/down with "up" = -z
without touching the data. Angles are logged in degrees, rates in deg/s,
altitude in ft, airspeed in kt, as the entity names say (``bank_deg``,
``roll_rate_deg_s``, ...).

Timelines
---------
``plan_time``  (duration, s)  planner trajectories, t = 0 at the plan's first node.
``sim_time``   (duration, s)  closed-loop runs, the run's ``t_s``.
``demo_time``  (duration, s)  demonstrations (raw / processed / aligned).
``iteration``  (sequence)     tuner history.

Entity layout
-------------
``<plan>/path``, ``<plan>/bank_deg``, ``<plan>/roll_rate_deg_s``, ``<plan>/heading_deg``, ``<plan>/summary``.
``<run>/path/{plan,truth,estimate}``, ``<run>/{truth,estimate}/body`` (pose),
``<run>/series/<quantity>/<source>`` with source in plan/truth/estimate/command/sensor,
``<run>/sensors/<sensor>_<unit>/<axis>``, ``<run>/gps_fixes``, ``<run>/link/<key>``,
``<run>/link_stats``, ``<run>/metrics``, ``<run>/status``, ``<run>/other/<key>/<source>``.
``<demos>/{raw,processed,aligned}/<i>/{path,bank_deg}``.
``<tuning>/{w_t,w_s,log10_ratio,g}``, ``<tuning>/upsilon_deg_s/{planned,flown,target}``.

Several recorders (threads or processes) that use the same ``app_id`` and
``recording_id`` produce ONE recording: streamed to the same viewer they merge
live; saved to separate files they merge when opened together
(``rerun a.rrd b.rrd``) or with ``rerun rrd merge a.rrd b.rrd -o all.rrd``.

Durability: each ``log_*`` call ends with a flush, so what was logged before a
crash is already in the ``.rrd`` (the OS page cache). A file whose writer died
has no RRD footer: ``verify_rrd(path, check_footers=False)`` accepts it and the
viewer loads it; ``rerun rrd optimize`` or ``migrate`` can add the footer.

Analytics: rerun 0.41 has no ``RERUN_ANALYTICS`` switch. Its analytics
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
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from planner.types import KT_TO_MPS

PLAN_TIME = "plan_time"
SIM_TIME = "sim_time"
DEMO_TIME = "demo_time"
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


def merge_rrd(inputs: list[str | Path], output: str | Path, *, timeout_s: float = 300.0) -> Path:
    """``rerun rrd merge`` several recordings into one file (analytics off). Raises OSError on failure."""
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    cmd = [str(find_rerun_executable()), "rrd", "merge", *map(str, inputs), "-o", str(output)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s,
                          env={**os.environ, **NO_ANALYTICS_ENV})
    if proc.returncode != 0:
        msg = (proc.stderr or proc.stdout).strip().splitlines()
        raise OSError(f"{output}: rerun rrd merge failed: {msg[-1] if msg else proc.returncode}")
    return output


def _finite_rows(t: np.ndarray, *values: np.ndarray) -> np.ndarray:
    mask = np.isfinite(t)
    for v in values:
        mask &= np.all(np.isfinite(v.reshape(v.shape[0], -1)), axis=1)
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


@dataclass
class _Logged:
    """What a Recorder has logged, so the default blueprint shows exactly that."""

    plans: list[str] = field(default_factory=list)
    runs: dict[str, list[str]] = field(default_factory=dict)  # prefix -> quantity groups present
    demos: list[str] = field(default_factory=list)
    tuning: list[str] = field(default_factory=list)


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
        self._logged = _Logged()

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
            ``.rrd`` file to write (overwritten), incrementally.
        connect
            True: stream to a viewer at ``rerun+http://127.0.0.1:9876/proxy``; a string: that gRPC URL.
        spawn
            Start a local viewer (analytics off) on the connect URL's port and stream to it;
            raises :class:`ViewerUnavailable` (after ~6 s) when the viewer cannot start.

        A connect URL with no viewer behind it is not an error: rerun buffers and retries, the file
        sink is written regardless; but ``open()`` then blocks ~5 s (rerun 0.41's first connection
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
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(path)))
        if url is not None:
            sinks.append(rr.GrpcSink(url))
        stream.set_sinks(*sinks)
        rec = cls(stream, rid, app_id, path, url)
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
        """Flush and close all sinks (writes the RRD footer). Idempotent.

        With an unreachable viewer this waits up to ~5 s for a last connection attempt (rerun's own limit).
        """
        if self._rec is None:
            return
        rec, self._rec = self._rec, None
        try:
            rec.flush(timeout_sec=2.0 if self.grpc_url else 60.0)
        except RuntimeError:
            pass
        rec.disconnect()

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # -- low-level helpers -----------------------------------------------------
    def _series(self, path: str, timeline: str, t: np.ndarray, y: np.ndarray, *, name: str,
                color: tuple[int, int, int], points: bool = False, sequence: bool = False) -> bool:
        t = np.asarray(t, dtype=float)
        y = np.asarray(y, dtype=float)
        ok = _finite_rows(t, y)
        if not ok.any():
            return False
        tc = rr.TimeColumn(timeline, sequence=t[ok].astype(np.int64)) if sequence else rr.TimeColumn(
            timeline, duration=t[ok])
        self._rec.send_columns(path, indexes=[tc], columns=rr.Scalars.columns(scalars=y[ok]))
        style = (rr.SeriesPoints(names=name, colors=[color], marker_sizes=[1.5]) if points
                 else rr.SeriesLines(names=name, colors=[color], widths=[1.5]))
        self._rec.log(path, style, static=True)
        return True

    def _path(self, path: str, xyz: np.ndarray, color: tuple[int, int, int], label: str) -> None:
        ok = np.all(np.isfinite(xyz), axis=1)
        if ok.sum() >= 2:
            self._rec.log(path, rr.LineStrips3D([xyz[ok]], colors=[color], radii=[0.6], labels=[label]), static=True)

    def _pose(self, path: str, t: np.ndarray, xyz: np.ndarray, euler_deg: np.ndarray,
              color: tuple[int, int, int]) -> None:
        quat = euler_to_quat_xyzw(*np.radians(euler_deg).T)
        ok = _finite_rows(t, xyz, quat)
        if not ok.any():
            return
        self._rec.send_columns(path, indexes=[rr.TimeColumn(SIM_TIME, duration=t[ok])],
                               columns=rr.Transform3D.columns(translation=xyz[ok], quaternion=quat[ok]))
        self._rec.log(f"{path}/fuselage", rr.Boxes3D(half_sizes=[BODY_HALF_SIZES_M], colors=[color], radii=[0.1]),
                      static=True)
        self._rec.log(f"{path}/axes", rr.Arrows3D(vectors=[[10, 0, 0], [0, 5, 0], [0, 0, 5]],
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
        self._rec.send_columns(f"{prefix}/position", indexes=[rr.TimeColumn(PLAN_TIME, duration=t)],
                               columns=rr.Points3D.columns(positions=xyz))
        summary = {**traj.metrics(), **{f"meta.{k}": v for k, v in getattr(traj, "meta", {}).items()}}
        self._rec.log(f"{prefix}/summary", rr.TextDocument(_markdown_table(f"plan {prefix}", summary),
                                                           media_type=rr.MediaType.MARKDOWN), static=True)
        if prefix not in self._logged.plans:
            self._logged.plans.append(prefix)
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
        groups: set[str] = set()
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
                if self._series(f"{prefix}/series/{group}/plan", SIM_TIME, tp, y, name="plan", color=COLORS["plan"]):
                    groups.add(group)

        for source, data in (("truth", truth), ("estimate", est)):
            t = data.get("t_s")
            if t is None:
                continue
            if all(k in data for k in POSITION_KEYS):
                xyz = np.stack([data[k] for k in POSITION_KEYS], axis=1)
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
                    if self._series(f"{prefix}/series/{group}/{src}", SIM_TIME, t, y, name=src, color=COLORS[src]):
                        groups.add(group)
                else:
                    self._series(f"{prefix}/other/{key}/{source}", SIM_TIME, t, y, name=f"{source} {key}",
                                 color=COLORS[source])

        self._log_sensors(prefix, sens, groups)
        self._log_link_stats(prefix, result.link_stats or {}, t_truth)
        status = getattr(result.status, "value", str(result.status))
        t_end = float(np.nanmax(t_truth)) if t_truth is not None and t_truth.size else 0.0
        self._rec.set_time(SIM_TIME, duration=t_end)
        self._rec.log(f"{prefix}/status", rr.TextLog(f"{status}: {result.message}",
                                                     level="INFO" if status == "completed" else "ERROR"))
        self._rec.reset_time()
        doc = {"status": status, "message": result.message, "seed": result.seed, "plan_t0_s": plan_t0_s,
               **{str(k): v for k, v in (result.metrics or {}).items()},
               **{f"file.{k}": v for k, v in (result.files or {}).items()}}
        self._rec.log(f"{prefix}/metrics", rr.TextDocument(_markdown_table(f"run {prefix}", doc),
                                                           media_type=rr.MediaType.MARKDOWN), static=True)
        self._logged.runs[prefix] = [g for g in GROUP_ORDER if g in groups]
        self.flush()

    def _log_sensors(self, prefix: str, sens: dict[str, np.ndarray], groups: set[str]) -> None:
        t = sens.get("t_s")
        if t is None:
            return
        if all(f"gps_{a}_m" in sens for a in "xyz"):
            xyz = np.stack([sens[f"gps_{a}_m"] for a in "xyz"], axis=1)
            ok = np.all(np.isfinite(xyz), axis=1)
            if ok.any():
                self._rec.log(f"{prefix}/gps_fixes", rr.Points3D(xyz[ok], colors=[COLORS["sensor"]], radii=[0.8]),
                              static=True)
        for key, y in sens.items():
            if key == "t_s" or y.shape != t.shape:
                continue
            m = _AXIS_KEY.match(key)
            if key in SENSOR_QUANTITIES:
                group = SENSOR_QUANTITIES[key]
                if self._series(f"{prefix}/series/{group}/sensor", SIM_TIME, t, y, name=f"sensor {key}",
                                color=COLORS["sensor"], points=True):
                    groups.add(group)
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
            self._rec.log(f"{prefix}/link_stats", rr.TextDocument(_markdown_table(f"link {prefix}", scalars_left),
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
        if prefix not in self._logged.demos:
            self._logged.demos.append(prefix)
        self.flush()

    # -- tuning ------------------------------------------------------------------
    def log_tuning_history(self, history: Sequence[dict[str, Any]], prefix: str = "tuning",
                           target_upsilon_deg_s: float | None = None) -> None:
        """Tuner iterations on the ``iteration`` sequence timeline (``entry['iteration']`` or the list index).

        Reads w_t, w_s (or ``weights`` with .w_t/.w_s), g, upsilon_planned_deg_s, upsilon_flown_deg_s,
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
                           ("log10_ratio", ratio, COLORS["command"]), ("g", col("g"), COLORS["truth"]),
                           ("upsilon_deg_s/planned", col("upsilon_planned_deg_s"), COLORS["plan"]),
                           ("upsilon_deg_s/flown", col("upsilon_flown_deg_s"), COLORS["truth"]),
                           ("upsilon_deg_s/target", target, COLORS["target"])):
            self._series(f"{prefix}/{name}", ITERATION, it, y, name=name, color=c, sequence=True)
        known = {"iteration", "w_t", "wt", "w_s", "ws", "weights", "g", "upsilon_planned_deg_s", "upsilon_flown_deg_s",
                 "upsilon_target_deg_s", "target_upsilon_deg_s"}
        extra = sorted({k for h in history for k, v in h.items() if k not in known
                        and isinstance(v, (int, float, np.floating, np.integer)) and not isinstance(v, bool)})
        for k in extra:
            self._series(f"{prefix}/other/{k}", ITERATION, it, col(k), name=k, color=COLORS["sensor"], sequence=True)
        if prefix not in self._logged.tuning:
            self._logged.tuning.append(prefix)
        self.flush()

    # -- blueprint ---------------------------------------------------------------
    def send_default_blueprint(self, kind: str = "run") -> None:
        """Send a layout for ``kind`` in {"plan", "run", "demo", "tuning", "all"} built from what was logged
        (defaults to the standard prefixes when nothing of that kind was logged yet)."""
        if self._rec is None:
            return
        builders = {"plan": self._plan_view, "run": self._run_view, "demo": self._demo_view,
                    "tuning": self._tuning_view}
        if kind == "all":
            present = [k for k, v in (("run", self._logged.runs), ("plan", self._logged.plans),
                                      ("demo", self._logged.demos), ("tuning", self._logged.tuning)) if v]
            root: Any = rrb.Tabs(*(builders[k]() for k in present or ["run"]), name="heliturn")
        elif kind in builders:
            root = builders[kind]()
        else:
            raise ValueError(f"blueprint kind {kind!r} is not one of plan, run, demo, tuning, all")
        self._rec.send_blueprint(rrb.Blueprint(root, collapse_panels=True))
        self.flush()

    def _plan_view(self) -> Any:
        plans = self._logged.plans or ["plan"]
        series = [rrb.TimeSeriesView(name=q, origin="/", contents=[f"+ /{p}/{q}" for p in plans])
                  for q in ("bank_deg", "roll_rate_deg_s", "heading_deg")]
        return rrb.Horizontal(
            rrb.Spatial3DView(name="plan path (NED)", origin="/", contents=[f"+ /{p}/**" for p in plans]),
            rrb.Vertical(*series, rrb.TextDocumentView(name="plan summary", origin=f"/{plans[0]}/summary")),
            column_shares=[2, 1], name="plan")

    def _run_view(self) -> Any:
        runs = self._logged.runs or {"runs/run": list(GROUP_ORDER[:6])}
        groups = [g for g in GROUP_ORDER if any(g in gs for gs in runs.values())]
        series = [rrb.TimeSeriesView(name=g, origin="/", contents=[f"+ /{p}/series/{g}/**" for p in runs])
                  for g in groups]
        space = rrb.Spatial3DView(name="paths (NED)", origin="/", contents=[
            c for p in runs for c in (f"+ /{p}/path/**", f"+ /{p}/truth/**", f"+ /{p}/estimate/**",
                                      f"+ /{p}/gps_fixes")])
        first = next(iter(runs))
        details = rrb.Tabs(
            rrb.TextDocumentView(name="metrics", origin=f"/{first}/metrics"),
            rrb.TextLogView(name="status", origin="/", contents=[f"+ /{p}/status" for p in runs]),
            rrb.TimeSeriesView(name="sensors", origin="/", contents=[f"+ /{p}/sensors/**" for p in runs]),
            rrb.TimeSeriesView(name="link", origin="/", contents=[f"+ /{p}/link/**" for p in runs]),
            rrb.TextDocumentView(name="link stats", origin=f"/{first}/link_stats"),
            rrb.TimeSeriesView(name="other", origin="/", contents=[f"+ /{p}/other/**" for p in runs]))
        return rrb.Horizontal(rrb.Vertical(space, details, row_shares=[3, 2]), rrb.Grid(*series, grid_columns=2),
                              column_shares=[1, 1], name="run")

    def _demo_view(self) -> Any:
        demos = self._logged.demos or ["demos"]
        parts = []
        for part, title in (("raw", "I raw"), ("processed", "II smoothed"), ("aligned", "III time-aligned")):
            bank = rrb.TimeSeriesView(name=f"{title}: bank [deg]", origin="/",
                                      contents=[f"+ /{d}/{part}/**" for d in demos])
            if part == "aligned":
                parts.append(rrb.Vertical(bank, name=title))
            else:
                parts.append(rrb.Horizontal(
                    rrb.Spatial3DView(name=f"{title}: paths (NED)", origin="/",
                                      contents=[f"+ /{d}/{part}/**" for d in demos]), bank, name=title))
        return rrb.Tabs(*parts, name="demonstrations")

    def _tuning_view(self) -> Any:
        tun = self._logged.tuning or ["tuning"]
        return rrb.Grid(
            rrb.TimeSeriesView(name="weights", origin="/",
                               contents=[c for p in tun for c in (f"+ /{p}/w_t", f"+ /{p}/w_s")]),
            rrb.TimeSeriesView(name="log10(w_t/w_s)", origin="/", contents=[f"+ /{p}/log10_ratio" for p in tun]),
            rrb.TimeSeriesView(name="g", origin="/", contents=[f"+ /{p}/g" for p in tun]),
            rrb.TimeSeriesView(name="upsilon [deg/s]", origin="/", contents=[f"+ /{p}/upsilon_deg_s/**" for p in tun]),
            grid_columns=2, name="tuning")


def _spawn_viewer(url: str | None) -> None:
    """Start a detached native viewer listening on ``url``'s port, with analytics off (CI=1).

    Raises :class:`ViewerUnavailable` when nothing listens on the port afterwards (rerun's spawn
    itself waits up to ~6 s for the viewer and only warns).
    """
    port = 9876
    m = re.search(r":(\d+)/", url or "")
    if m:
        port = int(m.group(1))
    import rerun_bindings  # rerun 0.41's own spawn; its public rr.spawn() cannot pass an environment

    rerun_bindings.spawn(port=port, executable_path=str(find_rerun_executable()),
                         extra_env=[("RERUN_APP_ONLY", "true"), *NO_ANALYTICS_ENV.items()])
    with socket.socket() as s:
        s.settimeout(1.0)
        if s.connect_ex(("127.0.0.1", port)) != 0:
            raise ViewerUnavailable(f"spawned rerun viewer is not listening on 127.0.0.1:{port} "
                                    "(no display/GPU? use save_path= and open the .rrd later)")


def iter_entity_paths(rrd_path: str | Path) -> Iterable[str]:
    """Entity paths in an ``.rrd`` (via ``rerun rrd print``); for tests and debugging."""
    proc = subprocess.run([str(find_rerun_executable()), "rrd", "print", "--continue-on-error=true", str(rrd_path)],
                          capture_output=True, text=True, timeout=120, env={**os.environ, **NO_ANALYTICS_ENV})
    seen: dict[str, None] = {}
    for line in proc.stdout.splitlines():
        m = re.match(r"^Chunk\(\S+\) with \d+ rows .* - (/\S*) - data columns", line)
        if m:
            seen.setdefault(m.group(1), None)
    return list(seen)
