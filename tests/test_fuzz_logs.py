"""Hypothesis fuzzing of every flight-log reader: corrupt input gives a LogFormatError, never a traceback or a hang.

The quick subset runs a few dozen examples per format; the slow-marked test
runs 10,000 in all.
"""

from __future__ import annotations

import signal
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests import logfactory as lf
from tuning.extract import extract_turns
from tuning.logs import read_log
from tuning.record import LogFormatError

FORMATS = ("tlog", "bin", "log", "csv", "ulg")


@pytest.fixture(scope="module")
def seeds(tmp_path_factory) -> dict[str, bytes]:
    d = tmp_path_factory.mktemp("fuzzseeds")
    flight = lf.synthetic_flight(rate_hz=10.0, straight_s=3.0, ramp_s=2.0)
    out = {"tlog": lf.write_tlog(d / "f.tlog", flight), "bin": lf.write_dataflash(d / "f.bin", flight),
           "log": lf.write_dataflash(d / "f.log", flight, text=True),
           "csv": lf.write_heliturn(d / "f.csv", flight)}
    try:
        out["ulg"] = lf.write_ulog(d / "f.ulg", flight)
    except Exception:  # pragma: no cover - pyulog missing: the ULog reader is fuzzed where it is installed
        pass
    return {k: Path(v).read_bytes() for k, v in out.items() if v is not None}


@contextmanager
def _deadline(seconds: int):
    def boom(*_):
        raise TimeoutError(f"reader hung for more than {seconds} s")

    old = signal.signal(signal.SIGALRM, boom)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


mutation = st.tuples(st.sampled_from(["flip", "truncate", "insert", "zero", "duplicate"]),
                     st.floats(0.0, 1.0), st.binary(min_size=1, max_size=64), st.integers(1, 64))


def _mutate(data: bytes, ops) -> bytes:
    b = bytearray(data)
    for kind, where, junk, n in ops:
        i = int(where * max(len(b) - 1, 0))
        if kind == "flip" and b:
            for k in range(min(n, len(b) - i)):
                b[i + k] ^= 0xFF
        elif kind == "truncate":
            del b[i:]
        elif kind == "insert":
            b[i:i] = junk
        elif kind == "zero":
            b[i:i + n] = bytes(len(b[i:i + n]))
        elif kind == "duplicate":
            b[i:i] = b[i:i + n]
    return bytes(b)


def _check(tmp_path: Path, fmt: str, data: bytes) -> None:
    path = tmp_path / f"fuzz.{fmt}"
    path.write_bytes(data)
    with _deadline(20):
        try:
            rec = read_log(path)
        except LogFormatError as exc:
            msg = str(exc)
            assert msg and "\n" not in msg and str(path) in msg, msg
            return
        assert len(rec) >= 3 and np.all(np.diff(rec.t) > 0)
        extract_turns(rec, 90, 15)  # what the reader returns, extraction takes without a traceback


def _fuzz(seeds, tmp_path, fmt, ops):
    if fmt not in seeds:
        pytest.skip(f"no {fmt} seed log here")
    _check(tmp_path, fmt, _mutate(seeds[fmt], ops))


@pytest.mark.parametrize("fmt", FORMATS)
@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                 HealthCheck.too_slow])
@given(ops=st.lists(mutation, min_size=1, max_size=4))
def test_mutated_logs_quick(seeds, tmp_path, fmt, ops):
    _fuzz(seeds, tmp_path, fmt, ops)


@pytest.mark.slow
@pytest.mark.parametrize("fmt", FORMATS)
@settings(max_examples=2000, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                   HealthCheck.too_slow])
@given(ops=st.lists(mutation, min_size=1, max_size=6))
def test_mutated_logs_10000(seeds, tmp_path, fmt, ops):
    _fuzz(seeds, tmp_path, fmt, ops)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=4096), suffix=st.sampled_from([".tlog", ".bin", ".log", ".csv", ".ulg", ".txt"]))
def test_random_bytes_under_any_name(tmp_path, data, suffix):
    path = tmp_path / f"random{suffix}"
    path.write_bytes(data)
    with _deadline(20):
        try:
            read_log(path)
        except LogFormatError as exc:
            assert "\n" not in str(exc) and str(path) in str(exc)
