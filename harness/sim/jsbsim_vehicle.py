"""JSBSim adapter: the one place that talks to JSBSim.

The aircraft is data: its profile names the JSBSim model and, when it is not
one of JSBSim's own, the folder to load it from (``[jsbsim]``); JSBSim's own
models load from the jsbsim package's data directory
(``jsbsim.get_default_root_dir()``), nothing of their XML is copied.

Air start by the profile's recipe (``[airstart]``, :class:`harness.sim.airframe.
AirstartRecipe`; for the AH-1S ``simulation/do_simple_trim`` fails, see
shared/DESIGN.md and ``aircraft/ah1s.toml``): set ``ic/*`` for speed,
heading and height, ``run_ic()``; set the spin-up properties in order (for
the AH-1S: linear control mappings, the steady-flight trim tables, the rpm
governor); spin the rotor up for ``spinup_s`` of sim time with the body
frozen; copy the trim attitude the model computed into ``ic/*`` and
``run_ic()`` again; set the engage properties in order (for the AH-1S: the
AFCS pitch, roll and yaw channels with the stick feed-forward gains at 0, the
roll-attitude term at 0 so that lateral cyclic is a roll-rate command, and
the heading hold off). Pilot commands are then deviations from the
speed-scheduled trim, so :meth:`JsbsimVehicle.trim_command` is all zeros.

Frames and origin: NED, origin = the air-start point's latitude/longitude at
MSL altitude 0 (terrain elevation is set to 0 there), so ``p_ned_m[2] ==
-alt_msl_m`` and ``agl_m == alt_msl_m``. North/east come from the geodetic
offset to the start point on the local tangent plane of
:class:`planner.geodesy.GeoOrigin`, the projection the MAVLink adapter uses
(exact to centimetres over a few km).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

import jsbsim

from aircraft import DEFAULT_AIRCRAFT
from harness.sim.airframe import AirstartRecipe, DivergenceLimits, load_airstart  # noqa: F401  (re-exported)
from harness.sim.types import TURBULENCE_LEVELS, ActuatorCommand, ExitStatus, SimulationDiverged, TruthState
from planner.geodesy import GeoOrigin
from planner.units import FT_TO_M, KT_TO_FPS


_TURB_TYPE_MILSPEC = 3  # FGWinds::ttMilspec (Dryden spectrum)
# Properties _read reads (in its unpacking order) and _apply writes.
_TRUTH_PROPS = ("position/lat-geod-deg", "position/long-gc-deg", "position/h-sl-ft", "attitude/psi-rad",
                "velocities/v-north-fps", "velocities/v-east-fps", "velocities/v-down-fps", "attitude/phi-rad",
                "attitude/theta-rad", "velocities/p-rad_sec", "velocities/q-rad_sec", "velocities/r-rad_sec",
                "accelerations/a-pilot-x-ft_sec2", "accelerations/a-pilot-y-ft_sec2",
                "accelerations/a-pilot-z-ft_sec2", "velocities/vt-fps", "aero/beta-rad", "position/h-agl-ft",
                "propulsion/engine/rotor-rpm")
_CMD_PROPS = ("fcs/collective-cmd-norm", "fcs/aileron-cmd-norm", "fcs/elevator-cmd-norm", "fcs/rudder-cmd-norm")


class JsbsimVehicle:
    """A JSBSim model, air-started by its profile's recipe, behind the :class:`harness.sim.types.Vehicle` protocol.

    Parameters
    ----------
    aircraft : the profile (bundled name or TOML path) that names the JSBSim
        model, where to load it from and its air-start recipe
        (:func:`harness.sim.airframe.load_airstart`); or the recipe itself.
    rate_hz : JSBSim integration rate [Hz] (default: the profile's); each
        :meth:`step` runs ``round(dt_s * rate_hz)`` substeps (``dt_s`` must be
        an integer multiple).
    wind_speed_kt, wind_from_deg : steady wind, speed [kt] and the direction it
        blows FROM [deg true, clockwise from north].
    turbulence : one of :data:`TURBULENCE_LEVELS` (JSBSim's MIL-F-8785C Dryden model).
    seed : ``atmosphere/randomseed`` for the turbulence generator.
    lat_deg, lon_deg : geodetic position of the air start (the NED origin).
    spinup_s : rotor spin-up time with the body frozen [s] (default: the profile's).
    pitch_rate_gain : the recipe's ``"pitch_rate_gain"`` value (default: the
        profile's; for the AH-1S the AFCS pitch-rate damper,
        ``ap/afcs/adj/pitch-rate-ctrl-gain``, the model's own 0.727).
        Measured: at 0.727 the longitudinal cyclic saturates holding the steady
        pitch rate of a 45 deg banked turn; at half of it (with the controller's
        ``long_q_ff_per_rad_s`` halved too) such a turn is flown within
        acceptance. Changing it changes every pilot model tuned on this vehicle.
    limits : divergence bounds (default: the profile's ``[airstart.limits]``).
    """

    def __init__(
        self,
        rate_hz: float | None = None,
        wind_speed_kt: float = 0.0,
        wind_from_deg: float = 0.0,
        turbulence: str = "none",
        seed: int = 0,
        lat_deg: float = 34.95,
        lon_deg: float = -117.87,
        spinup_s: float | None = None,
        pitch_rate_gain: float | None = None,
        limits: DivergenceLimits | None = None,
        aircraft: str | Path | AirstartRecipe = DEFAULT_AIRCRAFT,
    ) -> None:
        recipe = aircraft if isinstance(aircraft, AirstartRecipe) else load_airstart(aircraft)
        self.recipe = recipe
        rate_hz = recipe.rate_hz if rate_hz is None else rate_hz
        spinup_s = recipe.spinup_s if spinup_s is None else spinup_s
        pitch_rate_gain = recipe.pitch_rate_gain if pitch_rate_gain is None else pitch_rate_gain
        if turbulence not in TURBULENCE_LEVELS:
            raise ValueError(
                f"turbulence {turbulence!r} is not one of {', '.join(TURBULENCE_LEVELS)}"
            )
        if not (rate_hz > 0 and math.isfinite(rate_hz)):
            raise ValueError(f"rate_hz must be a positive number, got {rate_hz!r}")
        if wind_speed_kt < 0 or not math.isfinite(wind_speed_kt):
            raise ValueError(f"wind_speed_kt must be a finite number >= 0, got {wind_speed_kt!r}")
        self.model = recipe.model
        self.rate_hz = float(rate_hz)
        self.wind_speed_kt = float(wind_speed_kt)
        self.wind_from_deg = float(wind_from_deg)
        self.turbulence = turbulence
        self.seed = int(seed)
        self.lat0_deg = float(lat_deg)
        self.lon0_deg = float(lon_deg)
        self._origin = GeoOrigin(lat_deg=self.lat0_deg, lon_deg=self.lon0_deg, alt_msl_m=0.0)
        self.spinup_s = float(spinup_s)
        if not (pitch_rate_gain >= 0 and math.isfinite(pitch_rate_gain)):
            raise ValueError(f"pitch_rate_gain must be a finite number >= 0, got {pitch_rate_gain!r}")
        self.pitch_rate_gain = float(pitch_rate_gain)
        self.limits = recipe.limits if limits is None else limits
        self.trim_bank_rad = 0.0
        self.trim_pitch_rad = 0.0
        self.trim_ay_mps2 = 0.0
        self.trim_airspeed_kt = 0.0
        self.trim_altitude_ft = 0.0
        self._fdm: jsbsim.FGFDMExec | None = None
        self._node_cache: tuple = (None, (), ())  # (fdm, property getters, setters), rebuilt per FDM
        self._substeps_for: dict[float, int] = {}  # dt_s -> JSBSim frames (substeps, cached)
        self._fast_cache: tuple | None = None  # (limits, step's pre-check bounds)
        self._t0_s = 0.0

    @classmethod
    def from_profile(cls, aircraft: str | Path = DEFAULT_AIRCRAFT, **kwargs: Any) -> "JsbsimVehicle":
        """The vehicle of a profile; keyword arguments (wind, turbulence, seed, ...) pass through."""
        return cls(aircraft=aircraft, **kwargs)

    @property
    def geodetic_origin(self) -> GeoOrigin:
        """Where ``p_ned_m = 0`` is: the air-start point's latitude/longitude at MSL altitude 0."""
        return self._origin

    # -- setup ---------------------------------------------------------------
    def _new_fdm(self) -> jsbsim.FGFDMExec:
        jsbsim.FGJSBBase().debug_lvl = 0  # no start-up banner on stdout (it would corrupt --json output)
        fdm = jsbsim.FGFDMExec(jsbsim.get_default_root_dir())
        fdm.set_debug_level(0)
        fdm["atmosphere/randomseed"] = self.seed
        where = self.recipe.aircraft_dir
        if where is not None:  # a model outside JSBSim's own aircraft folder (engines and systems beside it)
            fdm.set_aircraft_path(str(where))
        if not fdm.load_model(self.model):
            raise RuntimeError(f"JSBSim could not load model {self.model!r} from "
                               f"{where or jsbsim.get_default_root_dir()}")
        fdm.set_dt(1.0 / self.rate_hz)
        return fdm

    def _set_ic(self, fdm: jsbsim.FGFDMExec, airspeed_kt: float, altitude_ft: float, heading_deg: float,
                theta_rad: float, phi_rad: float) -> None:
        fdm["ic/lat-geod-deg"] = self.lat0_deg
        fdm["ic/long-gc-deg"] = self.lon0_deg
        fdm["ic/terrain-elevation-ft"] = 0.0
        fdm["ic/h-sl-ft"] = altitude_ft
        fdm["ic/psi-true-deg"] = heading_deg
        fdm["ic/theta-rad"] = theta_rad
        fdm["ic/phi-rad"] = phi_rad
        # Level flight at the requested true airspeed: set the NED ground
        # velocity = air velocity along the heading + the steady wind.
        psi = math.radians(heading_deg)
        wn, we = self._wind_ned_fps()
        v_fps = airspeed_kt * KT_TO_FPS
        fdm["ic/vn-fps"] = v_fps * math.cos(psi) + wn
        fdm["ic/ve-fps"] = v_fps * math.sin(psi) + we
        fdm["ic/vd-fps"] = 0.0
        fdm["ic/p-rad_sec"] = 0.0
        fdm["ic/q-rad_sec"] = 0.0
        fdm["ic/r-rad_sec"] = 0.0

    def _wind_ned_fps(self) -> tuple[float, float]:
        w = self.wind_speed_kt * KT_TO_FPS
        frm = math.radians(self.wind_from_deg)
        return -w * math.cos(frm), -w * math.sin(frm)

    def _apply_atmosphere(self, fdm: jsbsim.FGFDMExec, turbulence_on: bool) -> None:
        wn, we = self._wind_ned_fps()
        fdm["atmosphere/wind-north-fps"] = wn
        fdm["atmosphere/wind-east-fps"] = we
        fdm["atmosphere/wind-down-fps"] = 0.0
        ws, sev = TURBULENCE_LEVELS[self.turbulence]
        if turbulence_on and sev > 0:
            fdm["atmosphere/turb-type"] = _TURB_TYPE_MILSPEC
            fdm["atmosphere/turbulence/milspec/windspeed_at_20ft_AGL-fps"] = ws
            fdm["atmosphere/turbulence/milspec/severity"] = sev
        else:
            fdm["atmosphere/turb-type"] = 0

    def reset(self, airspeed_kt: float, altitude_ft: float, heading_deg: float) -> TruthState:
        """Air-start at ``airspeed_kt`` true airspeed, ``altitude_ft`` MSL, ``heading_deg`` true.

        Returns the truth at the end of the air start, which is ``t_s == 0``.
        """
        for name, v in (("airspeed_kt", airspeed_kt), ("altitude_ft", altitude_ft), ("heading_deg", heading_deg)):
            if not math.isfinite(v):
                raise ValueError(f"air start {name} must be finite, got {v!r}")
        rc = self.recipe
        if not rc.airspeed_min_kt <= airspeed_kt <= rc.airspeed_max_kt:
            raise ValueError(f"air start airspeed_kt={airspeed_kt:g} outside the supported "
                             f"{rc.airspeed_min_kt:g}..{rc.airspeed_max_kt:g} kt")
        if altitude_ft < rc.altitude_min_ft:
            raise ValueError(f"air start altitude_ft={altitude_ft:g} below the {rc.altitude_min_ft:g} ft minimum")
        fdm = self._new_fdm()
        self._apply_atmosphere(fdm, turbulence_on=False)
        self._set_ic(fdm, airspeed_kt, altitude_ft, heading_deg, 0.0, 0.0)
        if not fdm.run_ic():
            raise RuntimeError(f"JSBSim run_ic failed for the {self.model} air start")
        run_values = {"pitch_rate_gain": self.pitch_rate_gain, "heading_rad": math.radians(heading_deg)}
        self._set_properties(fdm, rc.spinup_properties, run_values)
        fdm[rc.freeze_property] = 0
        for _ in range(int(round(self.spinup_s * self.rate_hz))):
            fdm.run()
        theta = fdm[rc.trim_theta_property]
        phi = fdm[rc.trim_phi_property]
        fdm[rc.freeze_property] = 1
        self._set_ic(fdm, airspeed_kt, altitude_ft, heading_deg, theta, phi)
        if not fdm.run_ic():
            raise RuntimeError(f"JSBSim run_ic (after rotor spin-up) failed for the {self.model} air start")
        self._set_properties(fdm, rc.engage_properties, run_values)
        self._apply_atmosphere(fdm, turbulence_on=True)
        # run_ic() does not run FGWinds: until the next frame the air data
        # (vt, beta, ...) ignore the wind. One frame with the body frozen
        # brings them up to date without moving the aircraft.
        self._apply(self.trim_command(), fdm)
        fdm[rc.freeze_property] = 0
        fdm.run()
        fdm[rc.freeze_property] = 1
        self._fdm = fdm
        self._t0_s = fdm.get_sim_time()
        self.trim_bank_rad = float(phi)
        self.trim_pitch_rad = float(theta)
        self.trim_airspeed_kt = float(airspeed_kt)
        self.trim_altitude_ft = float(altitude_ft)
        self._apply(self.trim_command())
        truth = self._truth()
        self.trim_ay_mps2 = float(truth.f_b_mps2[1])
        return truth

    @staticmethod
    def _set_properties(fdm: jsbsim.FGFDMExec, props: tuple[tuple[str, float | str], ...],
                        run_values: dict[str, float]) -> None:
        for name, value in props:
            fdm[name] = run_values[value] if isinstance(value, str) else value

    def trim_command(self) -> ActuatorCommand:
        """The command that holds the air-start trim (the trim tables add the trim itself)."""
        return ActuatorCommand(collective=0.0, lateral=0.0, longitudinal=0.0, pedal=0.0)

    # -- stepping ------------------------------------------------------------
    def _apply(self, cmd: ActuatorCommand, fdm: jsbsim.FGFDMExec | None = None) -> None:
        fdm = self._require() if fdm is None else fdm
        w = self._nodes(fdm)[1]  # cached property nodes: ~15x cheaper than fdm[name] = value
        w[0](cmd.collective)
        w[1](cmd.lateral)
        w[2](cmd.longitudinal)
        w[3](cmd.pedal)

    def _nodes(self, fdm: jsbsim.FGFDMExec) -> tuple[tuple, tuple]:
        """(getters of _TRUTH_PROPS, setters of _CMD_PROPS) of ``fdm``'s property nodes, cached per FDM."""
        cache = self._node_cache
        if cache[0] is not fdm:
            pm = fdm.get_property_manager()
            getters = tuple(pm.get_node(name).get_double_value for name in _TRUTH_PROPS)
            setters = tuple(pm.get_node(name).set_double_value for name in _CMD_PROPS)
            cache = self._node_cache = (fdm, getters, setters)
        return cache[1], cache[2]

    def _require(self) -> jsbsim.FGFDMExec:
        if self._fdm is None:
            raise RuntimeError("JsbsimVehicle.reset() must be called before step()")
        return self._fdm

    def substeps(self, dt_s: float) -> int:
        """JSBSim frames per control period ``dt_s`` (must be an integer multiple of 1/rate_hz)."""
        n = int(round(dt_s * self.rate_hz))
        if n < 1 or abs(n - dt_s * self.rate_hz) > 1e-6:
            raise ValueError(f"dt_s={dt_s!r} is not a positive integer multiple of 1/{self.rate_hz:g} s")
        return n

    def step(self, cmd: ActuatorCommand, dt_s: float) -> TruthState:
        """Hold ``cmd`` for ``dt_s`` seconds; return the truth at the end.

        Raises
        ------
        SimulationDiverged
            on a non-finite command or state (DIVERGED), attitude or rates out
            of bounds (DIVERGED), AGL below the limit (GROUND_CONTACT) or rotor
            rpm out of range (ROTOR_RPM).
        """
        fdm = self._require()
        # plain floats on the hot path: numpy on four scalars costs more than JSBSim's own frames
        c0, c1, c2, c3 = cmd.collective, cmd.lateral, cmd.longitudinal, cmd.pedal
        if not math.isfinite(c0 + c1 + c2 + c3):
            c = [c0, c1, c2, c3]
            if not all(math.isfinite(x) for x in c):
                raise SimulationDiverged(f"actuator command is not finite: {c}", ExitStatus.DIVERGED)
        cache = self._node_cache
        if fdm is not cache[0]:
            self._nodes(fdm)
            cache = self._node_cache
        w0, w1, w2, w3 = cache[2]
        # clamped to [-1, 1] as min(1, max(-1, c)) does for finite c (the same value), without its two calls
        w0(c0 if -1.0 <= c0 <= 1.0 else (1.0 if c0 > 1.0 else -1.0))
        w1(c1 if -1.0 <= c1 <= 1.0 else (1.0 if c1 > 1.0 else -1.0))
        w2(c2 if -1.0 <= c2 <= 1.0 else (1.0 if c2 > 1.0 else -1.0))
        w3(c3 if -1.0 <= c3 <= 1.0 else (1.0 if c3 > 1.0 else -1.0))
        n = self._substeps_for.get(dt_s)
        if n is None:
            n = self._substeps_for[dt_s] = self.substeps(dt_s)
        run = fdm.run
        for _ in range(n):
            run()
        truth, v = self._read(fdm, cache[1])
        # Fast pre-check on the floats just read, against bounds a hair inside the limits (in the units of the
        # TruthState and of those floats); _check (exact, the one that words the error) only when it fails.
        fast = self._fast_cache
        if fast is None or fast[0] is not self.limits:
            self._fast_limits()
            fast = self._fast_cache
        _, (bank, pitch, rate, agl_m, rpm_lo, rpm_hi) = fast
        if not (math.isfinite(sum(v)) and abs(v[6]) < bank and abs(v[7]) < pitch
                and abs(v[9]) < rate and abs(v[10]) < rate and abs(v[11]) < rate
                and truth.agl_m > agl_m and rpm_lo < v[16] < rpm_hi):
            self._check(truth)
        return truth

    def _fast_limits(self) -> tuple[float, float, float, float, float, float]:
        """``self.limits`` as (bank, pitch [rad], rate [rad/s], AGL [m], rpm low, rpm high), each moved
        inwards by a relative 1e-9 (far more than the rounding of a unit conversion), so that a state
        inside them is inside the limits as :meth:`_check` tests them; cached per limits object."""
        lim = self.limits
        cache = self._fast_cache
        if cache is None or cache[0] is not lim:
            e = 1e-9
            cache = self._fast_cache = (lim, (
                math.radians(lim.bank_max_deg) * (1 - e), math.radians(lim.pitch_max_deg) * (1 - e),
                math.radians(lim.rate_max_deg_s) * (1 - e),
                (lim.agl_min_ft + e * max(1.0, abs(lim.agl_min_ft))) * FT_TO_M,
                lim.rotor_rpm_min + e * max(1.0, abs(lim.rotor_rpm_min)),
                lim.rotor_rpm_max - e * max(1.0, abs(lim.rotor_rpm_max))))
        return cache[1]

    def _check(self, s: TruthState) -> None:
        lim = self.limits
        vals = (*s.p_ned_m, *s.v_ned_mps, *s.euler_rad, *s.omega_b_rps, *s.f_b_mps2, s.airspeed_mps, s.rotor_rpm)
        if not math.isfinite(math.fsum(vals)):
            raise SimulationDiverged(f"JSBSim state is not finite at t={s.t_s:.2f} s", ExitStatus.DIVERGED)
        phi, theta = math.degrees(s.euler_rad[0]), math.degrees(s.euler_rad[1])
        if abs(phi) > lim.bank_max_deg:
            raise SimulationDiverged(f"bank {phi:.1f} deg beyond +-{lim.bank_max_deg:g} at t={s.t_s:.2f} s",
                                     ExitStatus.DIVERGED)
        if abs(theta) > lim.pitch_max_deg:
            raise SimulationDiverged(f"pitch {theta:.1f} deg beyond +-{lim.pitch_max_deg:g} at t={s.t_s:.2f} s",
                                     ExitStatus.DIVERGED)
        rate = math.degrees(max(abs(float(w)) for w in s.omega_b_rps))
        if rate > lim.rate_max_deg_s:
            raise SimulationDiverged(f"body rate {rate:.0f} deg/s beyond {lim.rate_max_deg_s:g} at t={s.t_s:.2f} s",
                                     ExitStatus.DIVERGED)
        agl_ft = s.agl_m / FT_TO_M
        if agl_ft < lim.agl_min_ft:
            raise SimulationDiverged(f"ground contact: AGL {agl_ft:.1f} ft below {lim.agl_min_ft:g} ft at "
                                     f"t={s.t_s:.2f} s", ExitStatus.GROUND_CONTACT)
        if not lim.rotor_rpm_min <= s.rotor_rpm <= lim.rotor_rpm_max:
            raise SimulationDiverged(f"rotor rpm {s.rotor_rpm:.0f} outside [{lim.rotor_rpm_min:g}, "
                                     f"{lim.rotor_rpm_max:g}] at t={s.t_s:.2f} s", ExitStatus.ROTOR_RPM)

    def _truth(self) -> TruthState:
        f = self._require()
        if f is not self._node_cache[0]:
            self._nodes(f)
        return self._read(f, self._node_cache[1])[0]

    def _read(self, f: jsbsim.FGFDMExec, getters: tuple) -> tuple[TruthState, tuple[float, ...]]:
        """The truth from ``f``'s property nodes (``getters``, of :data:`_TRUTH_PROPS`), and the floats of the
        state that :meth:`_check`'s finiteness sum covers, in its order (for :meth:`step`'s fast check)."""
        (g_lat, g_lon, g_h, g_psi, g_vn, g_ve, g_vd, g_phi, g_theta, g_p, g_q, g_r, g_ax, g_ay, g_az, g_vt, g_beta,
         g_agl, g_rpm) = getters  # one call each, unrolled: a comprehension over them costs ~0.25 us more
        lat, lon, h_sl, psi_raw = g_lat(), g_lon(), g_h(), g_psi()
        vn, ve, vd, phi, theta = g_vn(), g_ve(), g_vd(), g_phi(), g_theta()
        p, q, r, ax, ay, az = g_p(), g_q(), g_r(), g_ax(), g_ay(), g_az()
        vt, beta, h_agl, rpm = g_vt(), g_beta(), g_agl(), g_rpm()
        north, east = self._origin.geodetic_to_ne(lat, lon)
        alt_m = h_sl * FT_TO_M
        psi = math.atan2(math.sin(psi_raw), math.cos(psi_raw))
        vn, ve, vd = vn * FT_TO_M, ve * FT_TO_M, vd * FT_TO_M
        ax, ay, az = ax * FT_TO_M, ay * FT_TO_M, az * FT_TO_M
        airspeed = vt * FT_TO_M
        v = (north, east, -alt_m, vn, ve, vd, phi, theta, psi, p, q, r, ax, ay, az, airspeed, rpm)
        a = np.array(v)  # one array, five (3,) views: np.array costs ~1 us a call here
        return TruthState(  # positional, in the field order (13 keywords cost ~0.3 us a call)
            f.get_sim_time() - self._t0_s, a[0:3], a[3:6], a[6:9], a[9:12], a[12:15], airspeed, beta, alt_m,
            h_agl * FT_TO_M, lat, lon, rpm), v

    # -- diagnostics ---------------------------------------------------------
    def property(self, name: str) -> float:
        """Read a JSBSim property by its JSBSim name (for tests and diagnostics)."""
        return float(self._require()[name])

    def set_property(self, name: str, value: float) -> None:
        """Write a JSBSim property (tests use it to force failures)."""
        self._require()[name] = value
