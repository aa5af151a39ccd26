"""The coordinated-turn planner (paper section 3.2) as a CasADi NLP solved by IPOPT.

Formulation
-----------
Multiple shooting, ``N`` intervals (``N + 1`` nodes), one RK4 step per
interval, free final time ``T``.

* state ``[psi, v, phi, phi_dot]`` per node, controls ``[phi_ddot, a]`` per
  interval (piecewise constant). When the request allows no speed change
  (``speed_band_kt == 0``, the default) a smaller transcription is used with
  ``v`` a parameter (state ``[psi, phi, phi_dot]``, control ``phi_ddot``);
* dynamics: ``psi' = g tan(phi) / v`` (the coordinated-turn relation
  ``tan(phi) = v psi' / g``), ``v' = a``, ``phi'' = phi_ddot``;
* boundary: wings level and roll rate zero at both ends, ``psi(0) = 0``,
  ``psi(T) = delta_psi`` exactly, ``v(0) = v(T) =`` the requested airspeed;
* envelope at every node: bank, roll rate, roll acceleration, airspeed band,
  longitudinal acceleration, total horizontal acceleration
  ``a^2 + (g tan phi)^2``, horizontal jerk ``g sec^2(phi) phi_dot``, duration.

Positions do not enter cost or constraints, so they are integrated after the
solve (``x' = v cos psi``, ``y' = v sin psi``); this keeps the NLP small.

Cost
----
``(w_t * L / L_ref + w_s * S / S_ref) / (w_t + w_s)`` with ``L = integral v dt``
(length, m) and ``S = integral phi_ddot^2 dt`` (rad^2/s^3) as the smooth
surrogate of the paper's "sum of roll rates". Why roll *acceleration*: the
paper's sum of |phi_dot| is non-smooth and, for a single-peak bank profile,
equal to twice the peak bank *whatever the roll rate*: it trades peak bank
against length, but rolling at the roll-rate limit costs nothing extra, so
``upsilon`` sits at twice the roll-rate limit wherever roll rates are well
above the smoothing ``eps`` (measured); ``integral phi_dot^2`` identifies a
narrower band. Penalising ``phi_ddot^2`` keeps ``upsilon`` monotone in
``w_t / w_s`` over the paper's range and converges with the mesh (see tests,
``benchmarks/planner.py`` and ``benchmarks/smoothness.py``).

The smoothness term is selectable (``TurnPlanner(..., smoothness=...)``, see
:data:`SMOOTHNESS_TERMS`): ``"phi_ddot_sq"`` (the default above),
``"abs_phi_dot"`` (the paper's literal sum of |roll rate|, smoothed as
``sqrt(phi_dot^2 + eps^2) - eps``) and ``"phi_dot_sq"``. Each has its own
fixed ``S_ref``; weights learned under one term mean nothing under another.
``L_ref``/``S_ref`` are fixed constants (not
request-dependent) that centre the identifiable band of ``log10(w_t/w_s)``
on the paper's Table 1 range; dividing by ``w_t + w_s`` only conditions the
problem, it does not move the optimum.

Weights and the request (airspeed, heading change) are NLP *parameters*: a
new weight re-solves the same compiled problem, warm-started from the previous
solution when the step is small.
"""

from __future__ import annotations

import contextlib
import math
import os
import time
import warnings
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from .codegen import CodegenFallback, compiled_nlp
from .types import (FT_TO_M, G_MPS2, KT_TO_MPS, Envelope, EnvelopeError, PlannerConfigError, PlannerInfeasible,
                    PlanResult, Trajectory, TurnRequest, Weights, WeightsError)

L_REF_M = 1.0
S_REF = 3.0e-6  # reference of the default term, phi_ddot_sq (kept: Table 1 and the tests depend on it)

DEFAULT_SMOOTHNESS = "phi_ddot_sq"
SMOOTHNESS_TERMS: dict[str, str] = {
    "phi_ddot_sq": "integral of phi_ddot^2 dt [rad^2/s^3] (default; the smooth surrogate)",
    "abs_phi_dot": "sum over the nodes of |phi_dot| h, |.| as sqrt(phi_dot^2 + eps^2) - eps [rad] (the paper's)",
    "phi_dot_sq": "integral of phi_dot^2 dt [rad^2/s]",
}
"""The selectable smoothness terms ``S`` of the cost, by name."""
# smoothing of |phi_dot| [rad/s] (0.57 deg/s). Smaller does not solve: at 60 kt, 90 deg, N = 100, cold
# starts at log10(w_t/w_s) in -8 .. 0 hit IPOPT's iteration cap in 12 of 13 cases with 1e-4 and 8 of 17
# with 1e-3, and in none with 1e-2 (measured). Below |phi_dot| ~ eps the term acts like phi_dot^2 / (2 eps).
ABS_EPS_RAD_S = 1e-2
# S_ref per term: fixed constants that put each term's range of log10(w_t/w_s) where the turn is neither
# on the duration bound nor on the bank limit near the paper's Table 1 range (-4 .. 3.3); measured at
# 60 kt, 90 deg with S_ref = 1: phi_dot_sq spans -8 .. -2.5, abs_phi_dot -7 .. -2 (benchmarks/smoothness.py).
_S_REFS = {"phi_ddot_sq": S_REF, "abs_phi_dot": 3.0e-5, "phi_dot_sq": 1.0e-5}


def smoothness_ref(name: str) -> float:
    """The fixed reference ``S_ref`` of a smoothness term (see the module docstring)."""
    return _S_REFS[check_smoothness(name)]
WARM_START_MAX_DLOG10 = 0.3
_BOUNDS_CACHE_SIZE = 16
_SATURATION_FRACTION = 0.995


@dataclass
class _Solution:
    x: ca.DM  # kept as CasADi returned them: a warm start passes them back without conversion
    lam_x: ca.DM
    lam_g: ca.DM
    log10_ratio: float
    request_key: tuple[float, float, float]


def smoothness_expr(name: str, phi_ddot: ca.SX, phi_dot: ca.SX, h: ca.SX) -> ca.SX:
    """The smoothness term ``S`` of the cost: ``phi_ddot`` (1, N) per interval, ``phi_dot`` (1, N+1) per node,
    ``h = T / N`` [s].

    The node sums are multiplied by ``h``: a bare sum over the nodes grows with
    N and with 1/T, so the same weights would mean a different trade at
    N = 50 and N = 200 and the sum would reward long turns for their sample
    count. With ``phi_dot = 0`` at both ends, ``h * sum`` is the trapezoidal
    integral.
    """
    if name == "phi_ddot_sq":
        return ca.sum2(h * phi_ddot**2)
    if name == "abs_phi_dot":  # the paper's "summation of roll rates", made differentiable at 0
        return ca.sum2(h * (ca.sqrt(phi_dot**2 + ABS_EPS_RAD_S**2) - ABS_EPS_RAD_S))
    if name == "phi_dot_sq":
        return ca.sum2(h * phi_dot**2)
    raise PlannerConfigError(f"unknown smoothness term {name!r} (expected one of {', '.join(SMOOTHNESS_TERMS)})")


def check_smoothness(name: object) -> str:
    """``name`` if it is a known smoothness term, else PlannerConfigError naming the choices."""
    if not isinstance(name, str) or name not in SMOOTHNESS_TERMS:
        raise PlannerConfigError(f"unknown smoothness term {name!r} (expected one of {', '.join(SMOOTHNESS_TERMS)})")
    return name


def solver_options(max_iter: int) -> tuple[dict, dict]:
    """nlpsol options of the (cold, warm) IPOPT solvers. The tolerances are the planner's accuracy: keep them."""
    base = {
        "print_time": False,
        "record_time": True,  # t_wall_total in stats(): the profile in benchmarks/planner.py
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "ipopt.max_iter": max_iter,
        "ipopt.tol": 1e-8,
        "ipopt.acceptable_tol": 1e-6,
        "ipopt.mu_strategy": "adaptive",
        "ipopt.linear_solver": "mumps",
        # the problem is small and well scaled: MUMPS's own scaling passes cost ~10 % of a solve (measured)
        "ipopt.mumps_scaling": 0,
        "ipopt.mumps_permuting_scaling": 0,
        # QAMD ordering instead of MUMPS's automatic choice: 3-5 % off a cold solve, 5-9 % off a warm one at
        # N = 100 and 200, the same iterates to ~1e-14, Table 1 unchanged (benchmarks/planner_options.py)
        "ipopt.mumps_pivot_order": 6,
    }
    warm = dict(base)
    warm.update(
        {
            "ipopt.warm_start_init_point": "yes",
            "ipopt.warm_start_bound_push": 1e-9,
            "ipopt.warm_start_bound_frac": 1e-9,
            "ipopt.warm_start_slack_bound_frac": 1e-9,
            "ipopt.warm_start_slack_bound_push": 1e-9,
            "ipopt.warm_start_mult_bound_push": 1e-9,
            "ipopt.mu_init": 1e-6,
        }
    )
    return base, warm


class _Transcription:
    """One compiled NLP: constant airspeed (state psi, phi, phi_dot; v a parameter)
    or variable airspeed (state psi, v, phi, phi_dot; control a)."""

    def __init__(self, envelope: Envelope, N: int, variable_speed: bool, max_iter: int,
                 smoothness: str = DEFAULT_SMOOTHNESS, s_ref: float = S_REF, codegen: bool = False):
        self.N = N
        self.variable_speed = variable_speed
        nx = 4 if variable_speed else 3
        nu = 2 if variable_speed else 1
        self.nx, self.nu = nx, nu
        X = ca.SX.sym("X", nx, N + 1)
        U = ca.SX.sym("U", nu, N)
        T = ca.SX.sym("T")
        # parameters: the weights (and the airspeed when it is constant). The
        # rest of the request enters through variable bounds, so a new request
        # or weight re-solves without rebuilding.
        P = ca.SX.sym("P", 3)
        w_t, w_s, v_par = P[0], P[1], P[2]
        xs = ca.SX.sym("xs", nx)
        us = ca.SX.sym("us", nu)
        if variable_speed:  # psi, v, phi, phi_dot | phi_ddot, a
            ode = ca.vertcat(G_MPS2 * ca.tan(xs[2]) / xs[1], us[1], xs[3], us[0])
        else:  # psi, phi, phi_dot | phi_ddot
            ode = ca.vertcat(G_MPS2 * ca.tan(xs[1]) / v_par, xs[2], us[0])
        f = ca.Function("f", [xs, us, v_par], [ode])
        h = T / N
        k1 = f(xs, us, v_par)
        k2 = f(xs + h / 2 * k1, us, v_par)
        k3 = f(xs + h / 2 * k2, us, v_par)
        k4 = f(xs + h * k3, us, v_par)
        step = ca.Function("step", [xs, us, T, v_par], [xs + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])

        g_list = [step(X[:, k], U[:, k], T, v_par) - X[:, k + 1] for k in range(N)]
        lbg: list[float] = [0.0] * (nx * N)
        ubg: list[float] = [0.0] * (nx * N)
        i_phi, i_pd = (2, 3) if variable_speed else (1, 2)
        phi, phid = X[i_phi, :], X[i_pd, :]
        # horizontal acceleration (centripetal g tan(phi), plus a) and jerk at every node
        if variable_speed:
            a_node = ca.horzcat(U[1, :], U[1, N - 1])
            g_list.append((a_node**2 + (G_MPS2 * ca.tan(phi)) ** 2).T)
            lbg += [-ca.inf] * (N + 1)
            ubg += [envelope.horizontal_accel_max_mps2**2] * (N + 1)
            length = ca.sum2(h * (X[1, :-1] + X[1, 1:]) / 2)
        else:
            length = v_par * T
        g_list.append((G_MPS2 * phid / ca.cos(phi) ** 2).T)
        lbg += [-envelope.horizontal_jerk_max_mps3] * (N + 1)
        ubg += [envelope.horizontal_jerk_max_mps3] * (N + 1)
        smooth = smoothness_expr(smoothness, U[0, :], phid, h)
        cost = (w_t * length / L_REF_M + w_s * smooth / s_ref) / (w_t + w_s)

        z = ca.vertcat(ca.vec(X), ca.vec(U), T)
        nlp = {"x": z, "p": P, "f": cost, "g": ca.vertcat(*g_list)}
        self.lbg = np.array(lbg)
        self.ubg = np.array(ubg)
        base, warm = solver_options(max_iter)
        self.cold = ca.nlpsol("turn_cold", "ipopt", nlp, dict(base))
        # the NLP functions IPOPT evaluates: CasADi's SX virtual machine, or a compiled library (codegen)
        self.library: Path | None = None
        source: dict | str = nlp
        if codegen:
            lib = compiled_nlp(self.cold, nlp)
            if lib is not None:
                try:
                    self.cold = ca.nlpsol("turn_cold", "ipopt", str(lib), dict(base))
                    source, self.library = str(lib), lib
                except RuntimeError as exc:  # a library that does not load (damaged): evaluate in SX
                    why = " ".join(str(exc).split())[:300]
                    with contextlib.suppress(OSError):  # so that the next planner builds it again
                        lib.unlink()
                    warnings.warn(f"compiled NLP functions {lib} do not load ({why}); removed it, the planner "
                                  "evaluates them in CasADi's SX virtual machine", CodegenFallback, stacklevel=4)
        self.warm = ca.nlpsol("turn_warm", "ipopt", source, warm)
        self.nz = int(z.shape[0])
        self._nlp = nlp
        # constant inputs converted once: numpy -> DM costs ~35 us per 400-vector (measured)
        self.lbg_dm = ca.DM(self.lbg)
        self.ubg_dm = ca.DM(self.ubg)

    def functions(self) -> dict[str, ca.Function]:
        """Cost, constraints and their derivatives as CasADi functions of (z, p), for other solvers."""
        z, p, f, g = self._nlp["x"], self._nlp["p"], self._nlp["f"], self._nlp["g"]
        return {
            "f": ca.Function("f", [z, p], [f]),
            "grad_f": ca.Function("grad_f", [z, p], [ca.gradient(f, z)]),
            "g": ca.Function("g", [z, p], [g]),
            "jac_g": ca.Function("jac_g", [z, p], [ca.jacobian(g, z)]),
        }

    def split(self, z: np.ndarray, v_mps: float) -> tuple[np.ndarray, np.ndarray, float]:
        """(states (N+1, 4) as psi, v, phi, phi_dot), (controls (N, 2) as phi_ddot, a), T."""
        N, nx, nu = self.N, self.nx, self.nu
        X = z[: nx * (N + 1)].reshape(N + 1, nx)
        U = z[nx * (N + 1): nx * (N + 1) + nu * N].reshape(N, nu)
        if not self.variable_speed:
            X = np.column_stack([X[:, 0], np.full(N + 1, v_mps), X[:, 1], X[:, 2]])
            U = np.column_stack([U[:, 0], np.zeros(N)])
        return X, U, float(z[-1])

    def pack(self, X: np.ndarray, U: np.ndarray, T: float) -> np.ndarray:
        if not self.variable_speed:
            X, U = X[:, [0, 2, 3]], U[:, [0]]
        return np.concatenate([X.ravel(), U.ravel(), [T]])


class TurnPlanner:
    """Plans coordinated turns for one envelope and mesh size; re-solves cheaply.

    Parameters
    ----------
    envelope : Envelope
    nodes : int
        Number of shooting intervals N (the trajectory has N + 1 samples).
    warm_start : bool
        Warm-start from the previous solution when the request is the same and
        ``|d log10(w_t/w_s)| <= 0.3`` (larger steps solve cold: measured faster).
    codegen : bool or None
        Evaluate the NLP functions from C compiled once per machine and cached
        (:mod:`planner.codegen`) instead of CasADi's SX virtual machine. The
        same solutions; a first build takes seconds to tens of seconds per
        problem shape. Without a compiler, or if the build fails, it warns
        (``CodegenFallback``) and evaluates in SX; :attr:`codegen_library`
        says which is in use. None (the default): on when the environment
        variable ``HELITURN_CODEGEN`` is ``1`` when the planner is built, so
        that tuners and the CLI can use it unchanged; off otherwise.
    """

    def __init__(self, envelope: Envelope, nodes: int = 100, warm_start: bool = True, max_iter: int = 500,
                 smoothness: str = DEFAULT_SMOOTHNESS, codegen: bool | None = None):
        self.smoothness = check_smoothness(smoothness)
        if not isinstance(nodes, int) or isinstance(nodes, bool) or nodes < 10 or nodes > 2000:
            raise PlannerConfigError(f"nodes must be an integer in [10, 2000], got {nodes!r}")
        self.envelope = envelope
        self.nodes = nodes
        self.warm_start = warm_start
        self.max_iter = max_iter
        self.codegen = os.environ.get("HELITURN_CODEGEN") == "1" if codegen is None else bool(codegen)
        self._last: _Solution | None = None
        self._tx: dict[bool, _Transcription] = {}
        self._bounds_cache: OrderedDict[tuple, tuple[ca.DM, ca.DM]] = OrderedDict()
        self.solves = 0
        self._transcription(False)  # build the common (constant-speed) problem up front

    def _transcription(self, variable_speed: bool) -> _Transcription:
        if variable_speed not in self._tx:
            self._tx[variable_speed] = _Transcription(self.envelope, self.nodes, variable_speed, self.max_iter,
                                                      self.smoothness, smoothness_ref(self.smoothness),
                                                      codegen=self.codegen)
        return self._tx[variable_speed]

    @property
    def codegen_library(self) -> Path | None:
        """The compiled library the constant-speed problem is evaluated from, or None (SX virtual machine)."""
        return self._tx[False].library

    def _bounds_dm(self, req: TurnRequest, tx: _Transcription, key: tuple) -> tuple[ca.DM, ca.DM]:
        """:meth:`_bounds` as DMs, kept for the last few requests (a tuner re-solves one request many times)."""
        ck = (tx.variable_speed, *key)
        hit = self._bounds_cache.get(ck)
        if hit is None:
            lbx, ubx = self._bounds(req, tx)
            hit = self._bounds_cache[ck] = (ca.DM(lbx), ca.DM(ubx))
            if len(self._bounds_cache) > _BOUNDS_CACHE_SIZE:
                self._bounds_cache.popitem(last=False)
        else:
            self._bounds_cache.move_to_end(ck)
        return hit

    # ------------------------------------------------------------------ helpers
    def _bounds(self, req: TurnRequest, tx: _Transcription) -> tuple[np.ndarray, np.ndarray]:
        env, N = self.envelope, self.nodes
        phi_max = env.effective_bank_max_rad
        p_max = math.radians(env.roll_rate_max_deg_s)
        pdd_max = math.radians(env.roll_accel_max_deg_s2)
        band = req.speed_band_kt
        v_lo = max(env.airspeed_min_kt, req.airspeed_kt - band) * KT_TO_MPS
        v_hi = min(env.airspeed_max_kt, req.airspeed_kt + band) * KT_TO_MPS
        a_max = env.longitudinal_accel_max_mps2
        big = 1e3
        lbX = np.tile([-big, v_lo, -phi_max, -p_max], (N + 1, 1))
        ubX = np.tile([big, v_hi, phi_max, p_max], (N + 1, 1))
        for k in (0, N):  # wings level, roll rate zero, requested airspeed at both ends
            lbX[k, 1:] = ubX[k, 1:] = [req.airspeed_mps, 0.0, 0.0]
        lbX[0, 0] = ubX[0, 0] = 0.0
        lbX[N, 0] = ubX[N, 0] = req.heading_change_rad  # heading change met exactly
        lbU = np.tile([-pdd_max, -a_max], (N, 1))
        ubU = np.tile([pdd_max, a_max], (N, 1))
        return tx.pack(lbX, lbU, 1.0), tx.pack(ubX, ubU, env.duration_max_s)

    def _initial_guess(self, req: TurnRequest, tx: _Transcription) -> np.ndarray:
        N = self.nodes
        v = req.airspeed_mps
        dpsi = req.heading_change_rad
        sign = 1.0 if dpsi > 0 else -1.0
        # a sin^2 bank profile peaking at ~15 deg (or less if the limit is tighter)
        phi_pk = min(math.radians(15.0), 0.8 * self.envelope.effective_bank_max_rad)
        # integral of tan(phi_pk sin^2) ~ tan(phi_pk)/2 * T
        T = abs(dpsi) * v / (G_MPS2 * math.tan(phi_pk) * 0.5)
        T = min(T, 0.9 * self.envelope.duration_max_s)
        s = np.linspace(0.0, 1.0, N + 1)
        phi = sign * phi_pk * np.sin(np.pi * s) ** 2
        phid = sign * phi_pk * np.pi / T * np.sin(2 * np.pi * s)
        psi = np.concatenate([[0.0], np.cumsum(G_MPS2 * np.tan(phi[:-1]) / v * T / N)])
        psi *= dpsi / psi[-1] if psi[-1] != 0 else 1.0
        X = np.stack([psi, np.full(N + 1, v), phi, phid], axis=1)
        pdd = sign * phi_pk * 2 * (np.pi / T) ** 2 * np.cos(2 * np.pi * (s[:-1] + 0.5 / N))
        U = np.stack([pdd, np.zeros(N)], axis=1)
        return tx.pack(X, U, T)

    # ------------------------------------------------------------------ solve
    def plan(self, request: TurnRequest, weights: Weights, *, warm: bool | None = None) -> PlanResult:
        """Solve for one request and weight pair. Raises EnvelopeError (a request outside the envelope),
        WeightsError or PlannerInfeasible."""
        request.validate(self.envelope)
        if not isinstance(weights, Weights):
            raise WeightsError(f"weights must be a Weights, got {type(weights).__name__}")
        tx = self._transcription(request.speed_band_kt > 0)
        # the ratio is all that matters; normalising keeps IPOPT well conditioned
        wn = weights.normalized(1.0)
        p = ca.DM([wn.w_t, wn.w_s, request.airspeed_mps])
        key = (request.airspeed_kt, request.heading_change_deg, request.speed_band_kt)
        lbx, ubx = self._bounds_dm(request, tx, key)
        lr_c = float(np.clip(weights.log10_ratio, -12, 12))
        use_warm = self.warm_start if warm is None else warm
        last = self._last
        can_warm = (
            use_warm
            and last is not None
            and last.request_key == key
            and abs(last.log10_ratio - lr_c) <= WARM_START_MAX_DLOG10
        )
        t0 = time.perf_counter()
        if can_warm:
            assert last is not None
            solver = tx.warm
            sol = solver(x0=last.x, lam_x0=last.lam_x, lam_g0=last.lam_g, p=p, lbx=lbx, ubx=ubx,
                         lbg=tx.lbg_dm, ubg=tx.ubg_dm)
        else:
            solver = tx.cold
            sol = solver(x0=self._initial_guess(request, tx), p=p, lbx=lbx, ubx=ubx, lbg=tx.lbg_dm,
                         ubg=tx.ubg_dm)
        stats = solver.stats()
        dt = time.perf_counter() - t0
        self.solves += 1
        status = str(stats.get("return_status", "unknown"))
        iters = int(stats.get("iter_count", 0))
        if status not in ("Solve_Succeeded", "Solved_To_Acceptable_Level"):
            self._last = None
            if can_warm:  # a failed warm start is retried cold before giving up
                return self.plan(request, weights, warm=False)
            raise PlannerInfeasible(
                f"planner found no feasible turn for {request.heading_change_deg:g} deg at {request.airspeed_kt:g} kt "
                f"(w_t={weights.w_t:g}, w_s={weights.w_s:g}): IPOPT status {status} after {iters} iterations",
                status=status,
                iterations=iters,
            )
        z = np.asarray(sol["x"]).ravel()
        self._last = _Solution(sol["x"], sol["lam_x"], sol["lam_g"], lr_c, key)
        traj = self._trajectory(z, request, tx)
        return PlanResult(
            success=True,
            trajectory=traj,
            cost=float(sol["f"]),
            iterations=iters,
            solve_time_s=dt,
            solver_status=status,
            weights=weights,
            request=request,
            saturation=self._saturation(traj),
        )

    def _trajectory(self, z: np.ndarray, req: TurnRequest, tx: _Transcription) -> Trajectory:
        N = self.nodes
        X, U, T = tx.split(z, req.airspeed_mps)
        t = np.linspace(0.0, T, N + 1)
        psi, v, phi, phid = X[:, 0], X[:, 1], X[:, 2], X[:, 3]
        # positions: trapezoidal integration of the node states
        hd = psi + math.radians(req.initial_heading_deg)
        dx = v * np.cos(hd)
        dy = v * np.sin(hd)
        h = T / N
        x = np.concatenate([[0.0], np.cumsum(h * (dx[:-1] + dx[1:]) / 2)])
        y = np.concatenate([[0.0], np.cumsum(h * (dy[:-1] + dy[1:]) / 2)])
        z_down = np.full(N + 1, -req.altitude_ft * FT_TO_M)
        return Trajectory(t, x, y, z_down, hd, phi, phid, v,
                          meta={"source": "planner", "phi_ddot": U[:, 0].tolist(), "nodes": N,
                                "smoothness": self.smoothness})

    def _saturation(self, traj: Trajectory) -> str | None:
        env = self.envelope
        if traj.duration >= _SATURATION_FRACTION * env.duration_max_s:
            return "duration"
        if traj.max_roll_rate >= _SATURATION_FRACTION * math.radians(env.roll_rate_max_deg_s):
            return "roll_rate"
        return None


_PLANNERS: dict[tuple[str, int, str, bool], TurnPlanner] = {}


def get_planner(envelope: Envelope, nodes: int = 100, smoothness: str = DEFAULT_SMOOTHNESS,
                codegen: bool | None = None) -> TurnPlanner:
    """A process-wide cached planner per (envelope, nodes, smoothness, codegen): building costs more than solving."""
    if codegen is None:
        codegen = os.environ.get("HELITURN_CODEGEN") == "1"
    key = (repr(envelope), nodes, check_smoothness(smoothness), bool(codegen))
    if key not in _PLANNERS:
        _PLANNERS[key] = TurnPlanner(envelope, nodes, smoothness=smoothness, codegen=codegen)
    return _PLANNERS[key]


def plan_turn(request: TurnRequest, weights: Weights, envelope: Envelope, nodes: int = 100,
              smoothness: str = DEFAULT_SMOOTHNESS) -> PlanResult:
    return get_planner(envelope, nodes, smoothness).plan(request, weights)
