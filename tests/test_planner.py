"""Planner tests against known answers (coordinated-turn geometry, envelope, monotonicity)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from aircraft import ProfileError
from planner import (
    G_MPS2,
    EnvelopeError,
    PlannerConfigError,
    WeightsError,
    PlannerInfeasible,
    TurnPlanner,
    TurnRequest,
    Weights,
    load_envelope,
)
from planner.codegen import CodegenFallback, cache_dir, find_compiler


@pytest.fixture(scope="module")
def env():
    return load_envelope("ah1s")


@pytest.fixture(scope="module")
def planner(env):
    return TurnPlanner(env, 100)


def _long_turn(planner):
    # length-light, smoothness-light enough to hold a plateau: a 180 deg turn at
    # a ratio where the bank limit is reached and held
    return planner.plan(TurnRequest(60, 180), Weights.from_log10_ratio(3.0))


def test_constant_bank_middle_has_coordinated_radius(planner, env):
    res = _long_turn(planner)
    tr = res.trajectory
    phi_max = env.effective_bank_max_rad
    plateau = np.abs(np.abs(tr.phi) - phi_max) < 1e-4
    assert plateau.sum() >= 10, "expected a held-bank plateau in a long length-heavy turn"
    idx = np.flatnonzero(plateau)
    # curvature radius from heading rate: R = v / psi_dot, compare with v^2 / (g tan phi)
    i0, i1 = idx[1], idx[-2]
    dpsi = tr.psi[i1] - tr.psi[i0]
    arc = np.trapezoid(tr.v[i0:i1 + 1], tr.t[i0:i1 + 1])
    radius_path = arc / abs(dpsi)
    v = tr.v[idx].mean()
    radius_theory = v**2 / (G_MPS2 * math.tan(phi_max))
    assert radius_path == pytest.approx(radius_theory, rel=2e-3)
    # and geometrically: positions on the plateau lie on a circle of that radius
    xs, ys = tr.x[i0:i1 + 1], tr.y[i0:i1 + 1]
    A = np.column_stack([xs, ys, np.ones_like(xs)])
    b = xs**2 + ys**2
    cx, cy, c = np.linalg.lstsq(A, b, rcond=None)[0]
    cx, cy = cx / 2, cy / 2
    r_fit = math.sqrt(c + cx**2 + cy**2)
    assert r_fit == pytest.approx(radius_theory, rel=5e-3)


@pytest.mark.parametrize("dh", [45.0, 90.0, -90.0, 135.0, 180.0, -170.0])
def test_final_heading_equals_request(planner, dh):
    res = planner.plan(TurnRequest(70, dh), Weights(970, 30))
    assert math.degrees(res.trajectory.delta_psi) == pytest.approx(dh, abs=0.1)
    assert res.success


@pytest.mark.parametrize("lr", [-4.0, -1.0, 1.5, 3.0, 4.5])
def test_every_node_inside_envelope(planner, env, lr):
    tr = planner.plan(TurnRequest(80, 90), Weights.from_log10_ratio(lr)).trajectory
    tol = 1e-6
    assert np.all(np.abs(tr.phi) <= env.effective_bank_max_rad + tol)
    assert np.all(np.abs(tr.phi_dot) <= math.radians(env.roll_rate_max_deg_s) + tol)
    pdd = np.asarray(tr.meta["phi_ddot"])
    assert np.all(np.abs(pdd) <= math.radians(env.roll_accel_max_deg_s2) + tol)
    assert np.all(G_MPS2 * np.abs(np.tan(tr.phi)) <= env.horizontal_accel_max_mps2 + 1e-5)
    jerk = G_MPS2 * np.abs(tr.phi_dot) / np.cos(tr.phi) ** 2
    assert np.all(jerk <= env.horizontal_jerk_max_mps3 + 1e-5)
    kt = tr.v / 0.514444
    assert np.all(kt >= env.airspeed_min_kt - 1e-6) and np.all(kt <= env.airspeed_max_kt + 1e-6)
    assert tr.duration <= env.duration_max_s + 1e-6
    # wings level and zero roll rate at both ends
    assert abs(tr.phi[0]) < 1e-9 and abs(tr.phi[-1]) < 1e-9
    assert abs(tr.phi_dot[0]) < 1e-9 and abs(tr.phi_dot[-1]) < 1e-9


def test_coordinated_turn_relation_at_every_node(planner):
    tr = planner.plan(TurnRequest(70, 90), Weights(970, 30)).trajectory
    # tan(phi) = v psi_dot / g. psi_dot from the RK4 intervals: compare the
    # integrated heading over each interval with the trapezoid of g tan(phi)/v
    rate = G_MPS2 * np.tan(tr.phi) / tr.v
    dpsi_model = np.diff(tr.t) * (rate[:-1] + rate[1:]) / 2
    assert np.allclose(np.diff(tr.psi), dpsi_model, atol=2e-4)
    # and the path is consistent with heading: dy/dx follows psi
    dx, dy = np.diff(tr.x), np.diff(tr.y)
    seg_heading = np.arctan2(dy, dx)
    mid_psi = (tr.psi[:-1] + tr.psi[1:]) / 2
    assert np.allclose(np.angle(np.exp(1j * (seg_heading - mid_psi))), 0, atol=2e-3)


def test_upsilon_monotone_in_ratio(planner):
    ratios = np.arange(-4.0, 3.01, 0.5)
    ups = [planner.plan(TurnRequest(60, 90), Weights.from_log10_ratio(lr)).trajectory.upsilon for lr in ratios]
    assert len(ratios) >= 8
    assert np.all(np.diff(ups) > 0), ups


def test_saturation_reported_at_roll_rate_limit(planner, env):
    res = planner.plan(TurnRequest(60, 90), Weights.from_log10_ratio(5.0))
    assert res.saturation == "roll_rate"
    assert math.degrees(res.trajectory.upsilon) == pytest.approx(2 * env.roll_rate_max_deg_s, rel=1e-3)


def test_left_mirrors_right(planner):
    r = planner.plan(TurnRequest(70, 90), Weights(970, 30)).trajectory
    l = planner.plan(TurnRequest(70, -90), Weights(970, 30)).trajectory
    m = r.mirrored()
    assert l.duration == pytest.approx(r.duration, rel=1e-6)
    for k in ("x", "y", "psi", "phi", "phi_dot"):
        assert np.allclose(getattr(l, k), getattr(m, k), atol=1e-5), k


def test_mesh_convergence(env):
    req, w = TurnRequest(60, 90), Weights(10, 990)
    u100 = TurnPlanner(env, 100).plan(req, w).trajectory.upsilon
    u200 = TurnPlanner(env, 200).plan(req, w).trajectory.upsilon
    assert abs(u100 - u200) / u200 < 1e-3


def test_warm_start_gives_same_optimum(env):
    p = TurnPlanner(env, 100)
    req = TurnRequest(70, 90)
    p.plan(req, Weights.from_log10_ratio(1.0))
    warm = p.plan(req, Weights.from_log10_ratio(1.2))
    cold = TurnPlanner(env, 100, warm_start=False).plan(req, Weights.from_log10_ratio(1.2))
    assert warm.trajectory.upsilon == pytest.approx(cold.trajectory.upsilon, rel=1e-5)
    assert warm.cost == pytest.approx(cold.cost, rel=1e-6)


def test_only_ratio_matters(planner):
    req = TurnRequest(70, 90)
    a = planner.plan(req, Weights(97, 3)).trajectory.upsilon
    b = planner.plan(req, Weights(970, 30)).trajectory.upsilon
    assert a == pytest.approx(b, rel=1e-6)


@pytest.mark.parametrize(
    "req, match",
    [
        (TurnRequest(20, 90), r"airspeed 20 kt is outside .*airspeed_min_kt=40"),
        (TurnRequest(200, 90), r"airspeed 200 kt is outside .*airspeed_max_kt=120"),
        (TurnRequest(70, 0), r"heading change 0 deg"),
        (TurnRequest(70, 190), r"heading change 190 deg is out of range"),
        (TurnRequest(70, -180), r"heading change -180 deg is out of range"),
        (TurnRequest(70, float("nan")), r"heading_change_deg must be a finite number"),
    ],
)
def test_request_errors_name_the_limit(planner, req, match):
    with pytest.raises(EnvelopeError, match=match):
        planner.plan(req, Weights(1, 1))


def test_negative_weights_rejected():
    with pytest.raises(WeightsError, match=r"weight w_t must be a finite number >= 0"):
        Weights(-1, 10)
    with pytest.raises(WeightsError, match=r"both 0"):
        Weights(0, 0)


def test_solver_failure_raises_infeasible(env):
    # one iteration cannot converge: the failure must surface as PlannerInfeasible
    p = TurnPlanner(env, 50, max_iter=1)
    with pytest.raises(PlannerInfeasible, match=r"IPOPT status Maximum_Iterations_Exceeded") as ei:
        p.plan(TurnRequest(70, 90), Weights(970, 30))
    assert ei.value.status == "Maximum_Iterations_Exceeded"


def test_bad_nodes_rejected(env):
    with pytest.raises(PlannerConfigError, match=r"nodes must be an integer"):
        TurnPlanner(env, 3)


def test_envelope_file_errors(tmp_path):
    bad = tmp_path / "x.toml"
    bad.write_text("[envelope]\nairspeed_min_kt = 40\n")
    with pytest.raises(ProfileError, match=r"x.toml: missing key envelope\."):
        load_envelope(str(bad))
    bad.write_text(
        "[envelope]\n" + "\n".join(f"{k} = 1.0" for k in (
            "airspeed_min_kt", "airspeed_max_kt", "bank_max_deg", "roll_rate_max_deg_s", "roll_accel_max_deg_s2",
            "horizontal_accel_max_mps2", "horizontal_jerk_max_mps3", "longitudinal_accel_max_mps2",
            "duration_max_s")) + "\nbogus = 2\n"
    )
    with pytest.raises(ProfileError, match=r"unknown key envelope.bogus"):
        load_envelope(str(bad))
    with pytest.raises(ValueError, match=r"unknown aircraft 'nope'"):
        load_envelope("nope")


# ---------------------------------------------------------------- compiled NLP functions (planner.codegen)

CODEGEN_N = 20  # small: a build takes ~1.5 s here
CODEGEN_RATIOS = (-3.0, 0.0, 1.5, 3.0)


def _metrics(res):
    tr = res.trajectory
    return np.array([tr.upsilon, tr.duration, tr.delta_psi, res.cost])


@pytest.fixture()
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("HELITURN_CACHE_DIR", str(tmp_path / "cache"))
    return tmp_path / "cache"


@pytest.fixture(scope="module")
def sx_reference(env):
    p = TurnPlanner(env, CODEGEN_N, warm_start=False)
    return {lr: _metrics(p.plan(TurnRequest(70, 90), Weights.from_log10_ratio(lr))) for lr in CODEGEN_RATIOS}


def _same_as_sx(planner, sx_reference):
    for lr in CODEGEN_RATIOS:
        got = _metrics(planner.plan(TurnRequest(70, 90), Weights.from_log10_ratio(lr), warm=False))
        assert np.allclose(got, sx_reference[lr], rtol=1e-9, atol=1e-12), (lr, got, sx_reference[lr])


def test_default_planner_does_not_compile(env, cache, monkeypatch):
    monkeypatch.delenv("HELITURN_CODEGEN", raising=False)
    assert TurnPlanner(env, CODEGEN_N).codegen_library is None
    monkeypatch.setenv("HELITURN_CODEGEN", "0")
    assert TurnPlanner(env, CODEGEN_N).codegen_library is None
    assert not cache.exists()


@pytest.mark.skipif(find_compiler() is None, reason="no C compiler")
def test_codegen_switched_on_by_the_environment(env, cache, monkeypatch):
    monkeypatch.setenv("HELITURN_CODEGEN", "1")
    lib = TurnPlanner(env, CODEGEN_N).codegen_library
    assert lib is not None and lib.parent == cache
    assert TurnPlanner(env, CODEGEN_N, codegen=False).codegen_library is None  # an explicit argument wins


@pytest.mark.skipif(find_compiler() is None, reason="no C compiler")
def test_codegen_builds_once_and_solves_the_same(env, cache, sx_reference):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error", CodegenFallback)
        p = TurnPlanner(env, CODEGEN_N, codegen=True)
    lib = p.codegen_library
    assert lib is not None and lib.parent == cache and lib.is_file()
    assert [f.name for f in cache.iterdir()] == [lib.name]  # no temporary file or build folder left behind
    _same_as_sx(p, sx_reference)
    # a second planner of the same problem loads the library, it does not rebuild it
    stamp = lib.stat().st_mtime_ns
    q = TurnPlanner(env, CODEGEN_N, codegen=True)
    assert q.codegen_library == lib and lib.stat().st_mtime_ns == stamp
    # warm starts go through the compiled functions too
    q.plan(TurnRequest(70, 90), Weights.from_log10_ratio(1.0))
    warm = q.plan(TurnRequest(70, 90), Weights.from_log10_ratio(1.2))
    cold = TurnPlanner(env, CODEGEN_N, warm_start=False).plan(TurnRequest(70, 90), Weights.from_log10_ratio(1.2))
    assert warm.cost == pytest.approx(cold.cost, rel=1e-9)


@pytest.mark.skipif(find_compiler() is None, reason="no C compiler")
def test_codegen_library_is_keyed_by_the_problem(env, cache):
    a = TurnPlanner(env, CODEGEN_N, codegen=True).codegen_library
    b = TurnPlanner(env, CODEGEN_N + 1, codegen=True).codegen_library
    c = TurnPlanner(env, CODEGEN_N, codegen=True, smoothness="phi_dot_sq").codegen_library
    assert len({a, b, c}) == 3


def test_codegen_without_compiler_falls_back(env, cache, monkeypatch, sx_reference):
    monkeypatch.setenv("CC", "no-such-compiler-heliturn")
    assert find_compiler() is None
    with pytest.warns(CodegenFallback, match=r"no C compiler found"):
        p = TurnPlanner(env, CODEGEN_N, codegen=True)
    assert p.codegen_library is None
    _same_as_sx(p, sx_reference)


def test_codegen_failed_build_falls_back(env, cache, monkeypatch, tmp_path, sx_reference):
    bad = tmp_path / "badcc"
    bad.write_text("#!/bin/sh\necho 'cc: internal error' >&2\nexit 3\n")
    bad.chmod(0o755)
    monkeypatch.setenv("CC", str(bad))
    with pytest.warns(CodegenFallback, match=r"building compiled NLP functions .* failed .*exited with 3"):
        p = TurnPlanner(env, CODEGEN_N, codegen=True)
    assert p.codegen_library is None
    assert not any(f.suffix == ".so" for f in cache.rglob("*"))  # nothing under a final name
    _same_as_sx(p, sx_reference)


@pytest.mark.skipif(find_compiler() is None, reason="no C compiler")
def test_codegen_damaged_library_is_removed_and_rebuilt(env, cache, sx_reference):
    lib = TurnPlanner(env, CODEGEN_N, codegen=True).codegen_library
    assert lib is not None
    lib.write_bytes(b"not a shared library")
    with pytest.warns(CodegenFallback, match=r"do not load"):
        p = TurnPlanner(env, CODEGEN_N, codegen=True)
    assert p.codegen_library is None and not lib.exists()
    _same_as_sx(p, sx_reference)
    assert TurnPlanner(env, CODEGEN_N, codegen=True).codegen_library == lib and lib.is_file()


def test_cache_dir_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.delenv("HELITURN_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "xdg" / "heliturn"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cache_dir() == tmp_path / "home" / ".cache" / "heliturn"
    monkeypatch.setenv("HELITURN_CACHE_DIR", str(tmp_path / "explicit"))
    assert cache_dir() == tmp_path / "explicit"


def test_bounds_stay_right_across_many_requests(env):
    # the planner keeps the bounds of its last few requests as DMs: cycle through more than it keeps
    p = TurnPlanner(env, 30)
    headings = [30.0 + 7.0 * k for k in range(20)] + [30.0, 121.0, -45.0]
    for dh in headings:
        tr = p.plan(TurnRequest(70, dh), Weights(970, 30)).trajectory
        assert math.degrees(tr.delta_psi) == pytest.approx(dh, abs=1e-6)


@pytest.mark.skipif(find_compiler() is None, reason="no C compiler")
def test_codegen_variable_speed_problem_solves_the_same(env, cache):
    req = TurnRequest(70, 90, speed_band_kt=5.0)
    w = Weights.from_log10_ratio(1.0)
    sx = TurnPlanner(env, CODEGEN_N).plan(req, w)
    p = TurnPlanner(env, CODEGEN_N, codegen=True)
    got = p.plan(req, w)
    assert p._tx[True].library is not None and p._tx[True].library != p.codegen_library
    assert np.allclose(_metrics(got), _metrics(sx), rtol=1e-9, atol=1e-12)
    assert np.allclose(got.trajectory.v, sx.trajectory.v, rtol=1e-9)
