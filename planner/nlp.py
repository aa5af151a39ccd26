"""The coordinated-turn planner (paper section 3.2) as a CasADi NLP solved by IPOPT.

Formulation
-----------
Multiple shooting, ``N`` intervals (``N + 1`` nodes), one RK4 step per
interval, free final time ``T``.

* state ``[psi, v, phi, phi_dot]`` per node, controls ``[phi_ddot, a]`` per
  interval (piecewise constant);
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
paper's sum of |phi_dot| is non-smooth and, for a fixed heading change, almost
fixed by the turn (integral of |phi_dot| is twice the peak bank), so it barely
trades against length; ``integral phi_dot^2`` saturates early and depends on
N. Penalising ``phi_ddot^2`` keeps ``upsilon`` monotone in ``w_t / w_s`` over
the paper's range and converges with the mesh (see tests and
``benchmarks/planner.py``). ``L_ref``/``S_ref`` are fixed constants (not
request-dependent) that centre the identifiable band of ``log10(w_t/w_s)``
on the paper's Table 1 range; dividing by ``w_t + w_s`` only conditions the
problem, it does not move the optimum.

Weights and the request (airspeed, heading change) are NLP *parameters*: a
new weight re-solves the same compiled problem, warm-started from the previous
solution when the step is small.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .types import G_MPS2, Envelope, EnvelopeError, PlannerInfeasible, PlanResult, Trajectory, TurnRequest, Weights

L_REF_M = 1.0
S_REF = 3.0e-6
WARM_START_MAX_DLOG10 = 0.3
_SATURATION_FRACTION = 0.995
_NX = 4  # psi, v, phi, phi_dot
_NU = 2  # phi_ddot, a


@dataclass
class _Solution:
    x: np.ndarray
    lam_x: np.ndarray
    lam_g: np.ndarray
    log10_ratio: float
    request_key: tuple[float, float, float]


class TurnPlanner:
    """Plans coordinated turns for one envelope and mesh size; re-solves cheaply.

    Parameters
    ----------
    envelope : Envelope
    nodes : int
        Number of shooting intervals N (the trajectory has N + 1 samples).
    warm_start : bool
        Warm-start from the previous solution when the request is the same and
        ``|d log10(w_t/w_s)| <= 0.3``.
    """

    def __init__(self, envelope: Envelope, nodes: int = 100, warm_start: bool = True, max_iter: int = 500):
        if not isinstance(nodes, int) or nodes < 10 or nodes > 2000:
            raise EnvelopeError(f"nodes must be an integer in [10, 2000], got {nodes!r}")
        self.envelope = envelope
        self.nodes = nodes
        self.warm_start = warm_start
        self._last: _Solution | None = None
        self.solves = 0
        self._build(max_iter)

    # ------------------------------------------------------------------ build
    def _build(self, max_iter: int) -> None:
        N = self.nodes
        env = self.envelope
        X = ca.SX.sym("X", _NX, N + 1)
        U = ca.SX.sym("U", _NU, N)
        T = ca.SX.sym("T")
        # parameters: the weights. The request enters only through variable
        # bounds (airspeed, heading change), so it too re-solves without rebuilding.
        P = ca.SX.sym("P", 2)
        w_t, w_s = P[0], P[1]

        xs = ca.SX.sym("xs", _NX)
        us = ca.SX.sym("us", _NU)
        ode = ca.vertcat(G_MPS2 * ca.tan(xs[2]) / xs[1], us[1], xs[3], us[0])
        f = ca.Function("f", [xs, us], [ode])
        h = T / N
        k1 = f(xs, us)
        k2 = f(xs + h / 2 * k1, us)
        k3 = f(xs + h / 2 * k2, us)
        k4 = f(xs + h * k3, us)
        step = ca.Function("step", [xs, us, T], [xs + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])

        g_list = []
        lbg: list[float] = []
        ubg: list[float] = []
        for k in range(N):
            g_list.append(step(X[:, k], U[:, k], T) - X[:, k + 1])
            lbg += [0.0] * _NX
            ubg += [0.0] * _NX
        # total horizontal acceleration and jerk at every node
        a_node = ca.horzcat(U[1, :], U[1, N - 1])
        acc2 = a_node**2 + (G_MPS2 * ca.tan(X[2, :])) ** 2
        jerk = G_MPS2 * X[3, :] / ca.cos(X[2, :]) ** 2
        g_list.append(acc2.T)
        lbg += [-ca.inf] * (N + 1)
        ubg += [env.horizontal_accel_max_mps2**2] * (N + 1)
        g_list.append(jerk.T)
        lbg += [-env.horizontal_jerk_max_mps3] * (N + 1)
        ubg += [env.horizontal_jerk_max_mps3] * (N + 1)

        length = ca.sum2(h * (X[1, :-1] + X[1, 1:]) / 2)
        smooth = ca.sum2(h * U[0, :] ** 2)
        cost = (w_t * length / L_REF_M + w_s * smooth / S_REF) / (w_t + w_s)

        z = ca.vertcat(ca.vec(X), ca.vec(U), T)
        nlp = {"x": z, "p": P, "f": cost, "g": ca.vertcat(*g_list)}
        self._lbg = np.array(lbg)
        self._ubg = np.array(ubg)
        base = {
            "print_time": False,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.max_iter": max_iter,
            "ipopt.tol": 1e-8,
            "ipopt.acceptable_tol": 1e-6,
            "ipopt.mu_strategy": "adaptive",
            "ipopt.linear_solver": "mumps",
        }
        self._cold = ca.nlpsol("turn_cold", "ipopt", nlp, dict(base))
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
        self._warm = ca.nlpsol("turn_warm", "ipopt", nlp, warm)
        self._nz = int(z.shape[0])

    # ------------------------------------------------------------------ helpers
    def _index(self) -> tuple[slice, slice, int]:
        N = self.nodes
        return slice(0, _NX * (N + 1)), slice(_NX * (N + 1), _NX * (N + 1) + _NU * N), self._nz - 1

    def _bounds(self, req: TurnRequest) -> tuple[np.ndarray, np.ndarray]:
        env, N = self.envelope, self.nodes
        phi_max = env.effective_bank_max_rad
        p_max = math.radians(env.roll_rate_max_deg_s)
        pdd_max = math.radians(env.roll_accel_max_deg_s2)
        band = req.speed_band_kt
        v_lo = max(env.airspeed_min_kt, req.airspeed_kt - band) * 0.514444
        v_hi = min(env.airspeed_max_kt, req.airspeed_kt + band) * 0.514444
        a_max = env.longitudinal_accel_max_mps2 if band > 0 else 0.0
        big = 1e3
        lbX = np.tile([-big, v_lo, -phi_max, -p_max], (N + 1, 1))
        ubX = np.tile([big, v_hi, phi_max, p_max], (N + 1, 1))
        for k in (0, N):  # wings level, roll rate zero at both ends
            lbX[k, 2:] = 0.0
            ubX[k, 2:] = 0.0
        lbX[0, 0] = ubX[0, 0] = 0.0
        lbX[N, 0] = ubX[N, 0] = req.heading_change_rad  # heading change met exactly
        for k in (0, N):  # enter and leave the turn at the requested airspeed
            lbX[k, 1] = ubX[k, 1] = req.airspeed_mps
        lbU = np.tile([-pdd_max, -a_max], (N, 1))
        ubU = np.tile([pdd_max, a_max], (N, 1))
        t_min = 1.0
        lbx = np.concatenate([lbX.ravel(), lbU.ravel(), [t_min]])
        ubx = np.concatenate([ubX.ravel(), ubU.ravel(), [env.duration_max_s]])
        return lbx, ubx

    def _initial_guess(self, req: TurnRequest) -> np.ndarray:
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
        return np.concatenate([X.ravel(), U.ravel(), [T]])

    # ------------------------------------------------------------------ solve
    def plan(self, request: TurnRequest, weights: Weights, *, warm: bool | None = None) -> PlanResult:
        """Solve for one request and weight pair. Raises EnvelopeError or PlannerInfeasible."""
        request.validate(self.envelope)
        if not isinstance(weights, Weights):
            raise EnvelopeError(f"weights must be a Weights, got {type(weights).__name__}")
        # the ratio is all that matters; normalising keeps IPOPT well conditioned
        wn = weights.normalized(1.0)
        p = np.array([wn.w_t, wn.w_s])
        lbx, ubx = self._bounds(request)
        key = (request.airspeed_kt, request.heading_change_deg, request.speed_band_kt)
        lr = weights.log10_ratio
        lr_c = float(np.clip(lr, -12, 12))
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
            sol = self._warm(x0=last.x, lam_x0=last.lam_x, lam_g0=last.lam_g, p=p, lbx=lbx, ubx=ubx,
                             lbg=self._lbg, ubg=self._ubg)
            stats = self._warm.stats()
        else:
            sol = self._cold(x0=self._initial_guess(request), p=p, lbx=lbx, ubx=ubx, lbg=self._lbg, ubg=self._ubg)
            stats = self._cold.stats()
        dt = time.perf_counter() - t0
        self.solves += 1
        status = str(stats.get("return_status", "unknown"))
        iters = int(stats.get("iter_count", 0))
        if not stats.get("success", False) and status not in ("Solve_Succeeded", "Solved_To_Acceptable_Level"):
            if can_warm:  # a failed warm start is retried cold before giving up
                self._last = None
                return self.plan(request, weights, warm=False)
            raise PlannerInfeasible(
                f"planner found no feasible turn for {request.heading_change_deg:g} deg at {request.airspeed_kt:g} kt "
                f"(w_t={weights.w_t:g}, w_s={weights.w_s:g}): IPOPT status {status} after {iters} iterations",
                status=status,
                iterations=iters,
            )
        z = np.asarray(sol["x"]).ravel()
        self._last = _Solution(z, np.asarray(sol["lam_x"]).ravel(), np.asarray(sol["lam_g"]).ravel(), lr_c, key)
        traj = self._trajectory(z, request)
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

    def _trajectory(self, z: np.ndarray, req: TurnRequest) -> Trajectory:
        N = self.nodes
        sx, su, it = self._index()
        X = z[sx].reshape(N + 1, _NX)
        T = float(z[it])
        t = np.linspace(0.0, T, N + 1)
        psi, v, phi, phid = X[:, 0], X[:, 1], X[:, 2], X[:, 3]
        # positions: trapezoidal integration of the (RK4-consistent) node states
        psi0 = math.radians(req.initial_heading_deg)
        hd = psi + psi0
        dx = v * np.cos(hd)
        dy = v * np.sin(hd)
        h = T / N
        x = np.concatenate([[0.0], np.cumsum(h * (dx[:-1] + dx[1:]) / 2)])
        y = np.concatenate([[0.0], np.cumsum(h * (dy[:-1] + dy[1:]) / 2)])
        z_down = np.full(N + 1, -req.altitude_ft * 0.3048)
        U = z[su].reshape(N, _NU)
        return Trajectory(t, x, y, z_down, hd, phi, phid, v,
                          meta={"source": "planner", "phi_ddot": U[:, 0].tolist(), "nodes": N})

    def _saturation(self, traj: Trajectory) -> str | None:
        env = self.envelope
        if traj.duration >= _SATURATION_FRACTION * env.duration_max_s:
            return "duration"
        if traj.max_roll_rate >= _SATURATION_FRACTION * math.radians(env.roll_rate_max_deg_s):
            return "roll_rate"
        return None


_PLANNERS: dict[tuple[str, int], TurnPlanner] = {}


def get_planner(envelope: Envelope, nodes: int = 100) -> TurnPlanner:
    """A process-wide cached planner per (envelope, nodes): building costs more than solving."""
    key = (repr(envelope), nodes)
    if key not in _PLANNERS:
        _PLANNERS[key] = TurnPlanner(envelope, nodes)
    return _PLANNERS[key]


def plan_turn(request: TurnRequest, weights: Weights, envelope: Envelope, nodes: int = 100) -> PlanResult:
    return get_planner(envelope, nodes).plan(request, weights)
