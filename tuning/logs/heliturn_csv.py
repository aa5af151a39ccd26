"""heliturn's own flight-record CSV: one row per sample, units in the column names.

Format (comma separated, UTF-8)::

    # heliturn flight record v1            <- optional comment lines start with '#'
    t_s,x_m,y_m,z_m,vn_mps,ve_mps,vd_mps,phi_deg,theta_deg,psi_deg,p_deg_s,q_deg_s,r_deg_s[,airspeed_mps]
    0.000,0.0,0.0,0.0,17.5,-30.31,0.0,0.0,2.0,300.0,0.0,0.0,0.0,35.0
    ...

=============  =====  ======================================================
column         unit   meaning
=============  =====  ======================================================
t_s            s      time, strictly increasing (any origin; read as t - t[0])
x_m, y_m, z_m  m      position NED (north, east, down) relative to the first fix
vn/ve/vd_mps   m/s    velocity NED
phi_deg        deg    roll (bank), right wing down positive
theta_deg      deg    pitch, nose up positive
psi_deg        deg    heading from north, clockwise; may be wrapped or unwrapped
p/q/r_deg_s    deg/s  body rates (roll, pitch, yaw)
airspeed_mps   m/s    optional; empty cells are NaN
=============  =====  ======================================================

Extra columns are ignored. Samples are kept on their own time base (no
resampling); rows with non-finite required values or non-increasing time are
dropped.
"""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path

import numpy as np

from planner.atomic import atomic_write
from tuning.logs.common import Stream, assemble_record
from tuning.record import FlightRecord, LogFormatError

COLUMNS = ("t_s", "x_m", "y_m", "z_m", "vn_mps", "ve_mps", "vd_mps", "phi_deg", "theta_deg",
           "psi_deg", "p_deg_s", "q_deg_s", "r_deg_s")
OPTIONAL = ("airspeed_mps",)
MAGIC = "# heliturn flight record v1"


def looks_like_heliturn_csv(head: bytes) -> bool:
    """True when the first non-comment line of the text starts with ``t_s,``."""
    for line in head.decode("utf-8", errors="replace").splitlines():
        if line.strip() and not line.startswith("#"):
            return line.strip().startswith("t_s,")
    return False


def write_heliturn_csv(record: FlightRecord, path: str | os.PathLike) -> Path:
    """Write ``record`` in heliturn CSV (heading unwrapped, as in the record)."""
    path = Path(path)
    cols = [record.t, record.x, record.y, record.z, record.vn, record.ve, record.vd,
            np.degrees(record.phi), np.degrees(record.theta), np.degrees(record.psi),
            np.degrees(record.p), np.degrees(record.q), np.degrees(record.r)]
    header = list(COLUMNS)
    if record.airspeed is not None:
        cols.append(record.airspeed)
        header.append("airspeed_mps")
    with atomic_write(path, newline="") as fh:
        fh.write(MAGIC + "\n")
        if record.source:
            fh.write(f"# source: {record.source} ({record.format})\n")
        w = csv.writer(fh)
        w.writerow(header)
        for row in np.column_stack(cols):
            w.writerow([repr(float(v)) for v in row])
    return path


def read_heliturn_csv(path: str | os.PathLike) -> FlightRecord:
    """Read a heliturn CSV (see module docstring) into a FlightRecord."""
    path = str(path)
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            lines = [ln for ln in fh if ln.strip() and not ln.startswith("#")]
    except UnicodeDecodeError:
        raise LogFormatError(f"{path}: not a text CSV file (undecodable bytes)") from None
    if not lines:
        raise LogFormatError(f"{path}: empty file (no header row)")
    rows = list(csv.reader(lines))
    header = [c.strip() for c in rows[0]]
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        raise LogFormatError(f"{path}: heliturn CSV column {missing[0]} missing"
                             + (f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""))

    def num(cell: str) -> float:
        try:
            return float(cell) if cell.strip() else math.nan
        except ValueError:
            return math.nan
    width = len(header)
    data = np.array([[num(c) for c in (r + [""] * width)[:width]] for r in rows[1:]],
                    dtype=float).reshape(-1, width)
    col = {name: data[:, k] for k, name in enumerate(header)}
    t = col["t_s"]
    rad = np.radians
    attitude = Stream("heliturn-csv", t, {"phi": rad(col["phi_deg"]), "theta": rad(col["theta_deg"]),
                                          "psi": rad(col["psi_deg"])})
    position = Stream("heliturn-csv", t, {"x": col["x_m"], "y": col["y_m"], "z": col["z_m"]})
    velocity = Stream("heliturn-csv", t, {"vn": col["vn_mps"], "ve": col["ve_mps"], "vd": col["vd_mps"]})
    rates = Stream("heliturn-csv", t, {"p": rad(col["p_deg_s"]), "q": rad(col["q_deg_s"]),
                                       "r": rad(col["r_deg_s"])})
    airspeed = None
    if "airspeed_mps" in col and np.isfinite(col["airspeed_mps"]).any():
        airspeed = Stream("heliturn-csv", t, {"airspeed": col["airspeed_mps"]})
    return assemble_record(path, "heliturn-csv", attitude=attitude, position=position,
                           velocity=velocity, rates=rates, airspeed=airspeed, max_rate_hz=None)
