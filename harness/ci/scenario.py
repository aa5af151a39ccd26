"""Scenario files: schema, validating loader, Monte Carlo samples.

A scenario is a TOML file (schema in ``scenarios/README.md``) describing one
air-started turn: initial conditions, the turn, the planner weights, wind and
turbulence, sensor-noise overrides, link faults, optional Monte Carlo
dispersions, and the expectations (corridors) a flown run must meet.

Every key is validated on load. Any problem raises :class:`ScenarioError`
with one line ``<file>: <dotted.key>: expected <what>, got <value>``.

Monte Carlo: sample ``i`` of a scenario with seed ``s`` draws each dispersed
quantity from its own stream ``SeedSequence(s, spawn_key=(i, k))`` where
``k`` is the quantity's fixed index in :data:`DISPERSIONS`. Sample ``i``
therefore never depends on ``count``, on worker count, or on which other
quantities are dispersed.

Size (~600 lines): the scenario schema and its validator; each key's check
sits next to its default so that the error for a key (``<file>: <key>:
expected ..., got ...``) and its documentation cannot drift apart.
"""

from __future__ import annotations

import fnmatch
import math
import re
import tomllib
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Iterable, Iterator, Sequence

import numpy as np

from aircraft import DEFAULT_AIRCRAFT
from planner.types import TurnRequest, Weights, WeightsError

from harness.sim.limits import BOUNDS
from harness.sim.loop import AirStart
from harness.sim.types import TURBULENCE_LEVELS as _TURBULENCE
from harness.sim.types import ExitStatus

TURBULENCE_LEVELS = tuple(_TURBULENCE)

# name -> (allowed distributions, support [lo, hi] the draws are clipped to, how it applies)
DISPERSIONS: dict[str, tuple[tuple[str, ...], tuple[float, float], str]] = {
    "wind_kt": (("uniform", "normal"), (0.0, 60.0), "replaces environment.wind_kt"),
    "wind_from_deg": (("uniform", "normal"), (0.0, 360.0), "replaces environment.wind_from_deg (wrapped to [0, 360))"),
    "airspeed_kt": (("uniform", "normal"), (-30.0, 30.0), "offset added to initial.airspeed_kt"),
    "sensor_noise_scale": (("uniform", "normal"), (0.0, 100.0), "multiplies every sensor noise sigma"),
    "turbulence_seed": (("integers",), (0.0, float(2**31 - 1)), "seed of the turbulence generator"),
    "link_loss_pct": (("uniform", "normal"), (0.0, 99.0), "replaces link.loss_pct"),
    "link_latency_ms": (("uniform", "normal"), (0.0, 5000.0), "replaces link.latency_ms"),
}
_DISPERSION_INDEX = {name: k for k, name in enumerate(DISPERSIONS)}
_RUN_SEED_STREAM = 1000  # spawn_key (i, 1000) gives sample i's run seed
_NAME_RE = re.compile(r"^[A-Za-z0-9_.\-]+$")
_SENSOR_KEY_RE = re.compile(r"^[a-z][a-z0-9_]*$")


_MISSING = object()  # "got" of a missing key


class ScenarioError(ValueError):
    """A scenario file is malformed; the one-line message names the file, the dotted key and the cause."""


# --------------------------------------------------------------------------- value types


InitialConditions = AirStart
"""A scenario's ``[initial]``: the loop's air-start state (true airspeed [kt], altitude [ft MSL], heading [deg])."""


@dataclass(frozen=True)
class TurnSpec:
    """The turn to plan and fly: signed heading change [deg], + right (clockwise), - left."""

    heading_change_deg: float

    @property
    def direction(self) -> str:
        return "right" if self.heading_change_deg > 0 else "left"


@dataclass(frozen=True)
class WeightsSpec:
    """Planner weights ``w_t``, ``w_s`` (dimensionless); ``file`` is the resolved learned-weights file, if any."""

    wt: float
    ws: float
    file: Path | None = None

    def weights(self) -> Weights:
        return Weights(self.wt, self.ws)


@dataclass(frozen=True)
class Environment:
    """Steady wind speed [kt], direction it blows FROM [deg true], turbulence level."""

    wind_kt: float = 0.0
    wind_from_deg: float = 0.0
    turbulence: str = "none"


@dataclass(frozen=True)
class LinkConditions:
    """MAVLink link faults: packet loss [%], one-way latency [ms], latency jitter (1 sigma) [ms]."""

    loss_pct: float = 0.0
    latency_ms: float = 0.0
    jitter_ms: float = 0.0


@dataclass(frozen=True)
class Distribution:
    """One dispersion. uniform: [low, high); normal: mean, sigma; integers: [low, high)."""

    dist: str
    low: float | None = None
    high: float | None = None
    mean: float | None = None
    sigma: float | None = None

    def draw(self, rng: np.random.Generator) -> float:
        if self.dist == "uniform":
            return float(rng.uniform(self.low, self.high))
        if self.dist == "normal":
            return float(rng.normal(self.mean, self.sigma))
        return float(rng.integers(int(self.low), int(self.high)))


@dataclass(frozen=True)
class MonteCarlo:
    """``count`` dispersed samples; ``dispersions`` maps a name of :data:`DISPERSIONS` to its distribution."""

    count: int
    dispersions: dict[str, Distribution] = field(default_factory=dict)


@dataclass(frozen=True)
class Expectations:
    """What a flown run must meet. None = not checked. Corridors hold at every sample from turn entry to exit."""

    bank_error_max_deg: float | None = None
    sideslip_max_deg: float | None = None
    altitude_error_max_ft: float | None = None
    airspeed_error_max_kt: float | None = None
    cross_track_max_m: float | None = None
    heading_error_max_deg: float | None = None
    bank_error_rms_deg: float | None = None
    sideslip_rms_deg: float | None = None
    final_heading_error_max_deg: float | None = None
    exit_status: str = ExitStatus.COMPLETED.value
    demos: Path | None = None
    upsilon_epsilon_deg_s: float | None = None
    upsilon_epsilon_sigmas: float | None = None
    upsilon_flown_vs_planned_max_pct: float | None = None


@dataclass(frozen=True)
class ScenarioSample:
    """One concrete run of a scenario: the nominal one (``index`` None) or Monte Carlo sample ``index``.

    ``seed`` seeds this run's random sources (sensor noise, link); the
    turbulence generator takes ``turbulence_seed``. ``sensor_noise_scale``
    multiplies every sensor noise sigma (after ``sensors`` overrides).
    """

    name: str
    scenario_name: str
    index: int | None
    seed: int
    aircraft: str
    control_hz: float
    initial: InitialConditions
    turn: TurnSpec
    weights: Weights | None
    environment: Environment
    sensors: dict[str, float]
    sensor_noise_scale: float
    turbulence_seed: int
    link: LinkConditions

    def turn_request(self) -> TurnRequest:
        """The planner request for this sample (constant airspeed)."""
        return TurnRequest(
            airspeed_kt=self.initial.airspeed_kt,
            heading_change_deg=self.turn.heading_change_deg,
            altitude_ft=self.initial.altitude_ft,
            initial_heading_deg=self.initial.heading_deg,
        )

    def to_dict(self) -> dict[str, Any]:
        d = _plain(asdict(self))
        d["weights"] = None if self.weights is None else {"wt": self.weights.w_t, "ws": self.weights.w_s}
        return d


@dataclass(frozen=True)
class Scenario:
    """A loaded, validated scenario file. ``weights`` is None when the file has no ``[weights]``."""

    name: str
    description: str
    path: Path
    aircraft: str
    seed: int
    control_hz: float
    tags: tuple[str, ...]
    initial: InitialConditions
    turn: TurnSpec
    weights: WeightsSpec | None
    environment: Environment
    sensors: dict[str, float]
    link: LinkConditions
    monte_carlo: MonteCarlo | None
    expect: Expectations

    def planner_weights(self) -> Weights:
        """The weights to plan with; raises :class:`ScenarioError` if the file gave none."""
        if self.weights is None:
            raise ScenarioError(f"{self.path}: weights: expected a [weights] table (wt, ws or file), got none")
        return self.weights.weights()

    def with_weights(self, weights: Weights, file: Path | None = None) -> "Scenario":
        """A copy flying ``weights`` instead (``heliturn validate`` overrides weights this way)."""
        return replace(self, weights=WeightsSpec(weights.w_t, weights.w_s, file))

    def turn_request(self) -> TurnRequest:
        return self.nominal().turn_request()

    def nominal(self) -> ScenarioSample:
        """The undispersed run, seeded with the scenario's seed."""
        return ScenarioSample(
            name=self.name, scenario_name=self.name, index=None, seed=self.seed, aircraft=self.aircraft,
            control_hz=self.control_hz, initial=self.initial, turn=self.turn,
            weights=None if self.weights is None else self.weights.weights(), environment=self.environment,
            sensors=dict(self.sensors), sensor_noise_scale=1.0, turbulence_seed=self.seed, link=self.link,
        )

    def sample(self, i: int) -> ScenarioSample:
        """Monte Carlo sample ``i`` (0-based), independent of ``count`` and of every other sample."""
        if self.monte_carlo is None:
            raise ScenarioError(f"{self.path}: monte_carlo: expected a [monte_carlo] table to draw sample {i}, got none")
        if not 0 <= i < self.monte_carlo.count:
            raise ScenarioError(f"{self.path}: monte_carlo.count: expected sample index in [0, {self.monte_carlo.count}), got {i}")
        drawn: dict[str, float] = {}
        for qname, dist in self.monte_carlo.dispersions.items():
            rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(self.seed, spawn_key=(i, _DISPERSION_INDEX[qname]))))
            lo, hi = DISPERSIONS[qname][1]
            value = dist.draw(rng)
            drawn[qname] = value % 360.0 if qname == "wind_from_deg" else min(max(value, lo), hi)
        run_seed = int(np.random.SeedSequence(self.seed, spawn_key=(i, _RUN_SEED_STREAM)).generate_state(1)[0])
        env, link = self.environment, self.link
        return ScenarioSample(
            name=f"{self.name}#{i}", scenario_name=self.name, index=i, seed=run_seed, aircraft=self.aircraft,
            control_hz=self.control_hz,
            initial=replace(self.initial, airspeed_kt=self.initial.airspeed_kt + drawn.get("airspeed_kt", 0.0)),
            turn=self.turn, weights=None if self.weights is None else self.weights.weights(),
            environment=replace(env, wind_kt=drawn.get("wind_kt", env.wind_kt),
                                wind_from_deg=drawn.get("wind_from_deg", env.wind_from_deg)),
            sensors=dict(self.sensors), sensor_noise_scale=drawn.get("sensor_noise_scale", 1.0),
            turbulence_seed=int(drawn.get("turbulence_seed", run_seed % (2**31 - 1))),
            link=replace(link, loss_pct=drawn.get("link_loss_pct", link.loss_pct),
                         latency_ms=drawn.get("link_latency_ms", link.latency_ms)),
        )

    @property
    def sample_count(self) -> int:
        """How many runs :meth:`samples` gives (1: the nominal run)."""
        return 1 if self.monte_carlo is None else self.monte_carlo.count

    def samples(self) -> "Samples":
        """The nominal run if there is no ``[monte_carlo]``, else its ``count`` samples: a lazy sequence
        (each sample is drawn when it is asked for; nothing proportional to ``count`` is built)."""
        return Samples(self)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able description for reports (paths as strings)."""
        return _plain(asdict(self))


class Samples(Sequence[ScenarioSample]):
    """A scenario's runs, drawn on demand: ``len``, indexing and iteration without a list of them."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario

    def __len__(self) -> int:
        return self.scenario.sample_count

    def __getitem__(self, i):  # type: ignore[override]
        if isinstance(i, slice):
            return [self[k] for k in range(*i.indices(len(self)))]
        n = len(self)
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError(f"sample {i} of {n}")
        return self.scenario.nominal() if self.scenario.monte_carlo is None else self.scenario.sample(i)

    def __iter__(self) -> Iterator[ScenarioSample]:
        for i in range(len(self)):
            yield self[i]


def _plain(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    return obj


# --------------------------------------------------------------------------- validation helpers


class _Table:
    """A TOML table being read: every key must be taken exactly once, leftovers are unknown keys."""

    def __init__(self, path: Path, prefix: str, data: Any):
        self.path, self.prefix = path, prefix
        if not isinstance(data, dict):
            self.fail("", "a table", data)
        self.data, self.used = data, set()

    def key(self, k: str) -> str:
        return f"{self.prefix}.{k}" if self.prefix and k else (self.prefix or k)

    def fail(self, k: str, expected: str, got: Any) -> None:
        shown = "nothing" if got is _MISSING else repr(got)
        shown = shown if len(shown) <= 60 else shown[:57] + "..."
        raise ScenarioError(f"{self.path}: {self.key(k)}: expected {expected}, got {shown}".replace("\n", " "))

    def has(self, k: str) -> bool:
        return k in self.data

    def raw(self, k: str) -> Any:
        self.used.add(k)
        return self.data[k]

    def number(self, k: str, default: float | None = None, *, lo: float = -math.inf, hi: float = math.inf,
               lo_open: bool = False, hi_open: bool = False, required: bool = False) -> float | None:
        if k not in self.data:
            if required:
                self.fail(k, "a number (missing required key)", _MISSING)
            return default
        v = self.raw(k)
        lo_s, hi_s = ("(" if lo_open else "[") + f"{lo:g}", f"{hi:g}" + (")" if hi_open else "]")
        what = f"a number in {lo_s}, {hi_s}"
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            self.fail(k, what, v)
        if v < lo or v > hi or (lo_open and v == lo) or (hi_open and v == hi):
            self.fail(k, what, v)
        return float(v)

    def integer(self, k: str, default: int | None = None, *, lo: int = 0, hi: int = 2**63 - 1,
                required: bool = False) -> int | None:
        if k not in self.data:
            if required:
                self.fail(k, "an integer (missing required key)", _MISSING)
            return default
        v = self.raw(k)
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            self.fail(k, f"an integer in [{lo}, {hi}]", v)
        return int(v)

    def string(self, k: str, default: str | None = None, *, choices: Iterable[str] | None = None,
               pattern: re.Pattern[str] | None = None, required: bool = False) -> str | None:
        if k not in self.data:
            if required:
                self.fail(k, "a string (missing required key)", _MISSING)
            return default
        v = self.raw(k)
        choices = tuple(choices) if choices is not None else None
        if not isinstance(v, str) or (choices is not None and v not in choices) or (pattern and not pattern.match(v)):
            what = ("one of " + ", ".join(repr(c) for c in choices)) if choices else (
                f"a string matching {pattern.pattern}" if pattern else "a string")
            self.fail(k, what, v)
        return v

    def table(self, k: str, required: bool = False) -> "_Table | None":
        if k not in self.data:
            if required:
                self.fail(k, "a table (missing required table)", _MISSING)
            return None
        return _Table(self.path, self.key(k), self.raw(k))

    def finish(self, allowed: Iterable[str] | None = None) -> None:
        extra = sorted(set(self.data) - self.used)
        if extra:
            allowed_s = ", ".join(sorted(allowed)) if allowed is not None else "none left"
            raise ScenarioError(f"{self.path}: {self.key(extra[0])}: unknown key (allowed here: {allowed_s})")


def _read_toml(path: Path, referenced_by: str = "") -> dict[str, Any]:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ScenarioError(f"{referenced_by or path}: expected an existing file, got {str(path)!r} (not found)") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: (TOML syntax): expected valid TOML, got {exc}".replace("\n", " ")) from None
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{path}: expected UTF-8 text, got byte {exc.object[exc.start]:#04x} at {exc.start}") from None
    except RecursionError:
        raise ScenarioError(f"{path}: (TOML syntax): expected valid TOML, got nesting too deep to read") from None
    except OSError as exc:
        raise ScenarioError(f"{referenced_by or path}: expected a readable file, got {exc}") from None


# --------------------------------------------------------------------------- section parsers

_EXPECT_BOUNDS = (
    "bank_error_max_deg", "sideslip_max_deg", "altitude_error_max_ft", "airspeed_error_max_kt", "cross_track_max_m",
    "heading_error_max_deg", "bank_error_rms_deg", "sideslip_rms_deg", "final_heading_error_max_deg",
    "upsilon_epsilon_deg_s", "upsilon_epsilon_sigmas", "upsilon_flown_vs_planned_max_pct",
)
_TOP_KEYS = ("name", "description", "aircraft", "seed", "control_hz", "tags", "initial", "turn", "weights",
             "environment", "sensors", "link", "monte_carlo", "expect")


def _weights(path: Path, t: _Table) -> WeightsSpec:
    if t.has("file"):
        if t.has("wt") or t.has("ws"):
            t.fail("file", "either file or inline wt/ws, not both", t.data["file"])
        rel = t.string("file")
        t.finish(("file",))
        wpath = (path.parent / rel).resolve()
        data = _read_toml(wpath, referenced_by=f"{path}: weights.file")
        inner = _Table(wpath, "weights", data.get("weights", None))
        return _weights_inline(wpath, inner, file=wpath)  # other keys there (provenance) are not ours to judge
    spec = _weights_inline(path, t)
    t.finish(("wt", "ws", "file"))
    return spec


def _weights_inline(path: Path, t: _Table, file: Path | None = None) -> WeightsSpec:
    wt = t.number("wt", lo=0.0, required=True)
    ws = t.number("ws", lo=0.0, required=True)
    try:
        Weights(wt, ws)
    except WeightsError as exc:
        t.fail("wt", f"valid weights ({exc})", (wt, ws))
    return WeightsSpec(wt, ws, file)


def _distribution(t: _Table, qname: str) -> Distribution:
    allowed, (lo, hi), _ = DISPERSIONS[qname]
    dist = t.string("dist", required=True, choices=allowed)
    if dist == "uniform":
        low = t.number("low", required=True, lo=lo, hi=hi)
        high = t.number("high", required=True, lo=lo, hi=hi)
        if not low < high:
            t.fail("high", f"a number above low={low:g}", high)
        d = Distribution(dist, low=low, high=high)
    elif dist == "normal":
        d = Distribution(dist, mean=t.number("mean", required=True, lo=lo, hi=hi),
                         sigma=t.number("sigma", required=True, lo=0.0, hi=hi - lo))
    else:
        low_i = t.integer("low", 0, lo=0, hi=int(hi) - 1)
        high_i = t.integer("high", int(hi), lo=1, hi=int(hi))
        if not low_i < high_i:
            t.fail("high", f"an integer above low={low_i}", high_i)
        d = Distribution(dist, low=float(low_i), high=float(high_i))
    t.finish({"uniform": ("dist", "low", "high"), "normal": ("dist", "mean", "sigma"),
              "integers": ("dist", "low", "high")}[dist])
    return d


def _monte_carlo(t: _Table) -> MonteCarlo:
    count = t.integer("count", required=True, **BOUNDS["monte_carlo_count"].schema())
    disp: dict[str, Distribution] = {}
    for qname in DISPERSIONS:
        sub = t.table(qname)
        if sub is not None:
            disp[qname] = _distribution(sub, qname)
    t.finish(("count", *DISPERSIONS))
    return MonteCarlo(count, disp)


def _expectations(path: Path, t: _Table) -> Expectations:
    kw: dict[str, Any] = {k: t.number(k, lo=0.0, lo_open=True) for k in _EXPECT_BOUNDS}
    kw["exit_status"] = t.string("exit_status", ExitStatus.COMPLETED.value, choices=[s.value for s in ExitStatus])
    demos = t.string("demos")
    t.finish(("demos", "exit_status", *_EXPECT_BOUNDS))
    has_eps = kw["upsilon_epsilon_deg_s"] is not None, kw["upsilon_epsilon_sigmas"] is not None
    if all(has_eps):
        t.fail("upsilon_epsilon_sigmas", "only one of upsilon_epsilon_deg_s, upsilon_epsilon_sigmas", kw["upsilon_epsilon_sigmas"])
    # upsilon_epsilon_* without demos is allowed: the caller (heliturn validate) hands the demos' upsilons over.
    if demos is not None:
        if not any(has_eps):
            t.fail("upsilon_epsilon_deg_s", "upsilon_epsilon_deg_s or upsilon_epsilon_sigmas with demos", _MISSING)
        dpath = (path.parent / demos).resolve()
        if not dpath.is_file():
            t.fail("demos", "an existing demos file (relative to the scenario file)", str(dpath))
        kw["demos"] = dpath
    return Expectations(**kw)


def _sensors(t: _Table, known: set[str] | frozenset[str] | None) -> dict[str, float]:
    out: dict[str, float] = {}
    for k in list(t.data):
        if known is not None and k not in known:
            raise ScenarioError(f"{t.path}: {t.key(k)}: unknown sensor key (known: {', '.join(sorted(known))})")
        if not _SENSOR_KEY_RE.match(k):
            t.fail(k, "a lower_snake_case sensor key", k)
        out[k] = t.number(k, **BOUNDS["sensor_value"].schema())
    return out


def parse_scenario(path: Path, data: dict[str, Any], known_sensor_keys: set[str] | frozenset[str] | None = None) -> Scenario:
    """Validate an already-parsed TOML document ``data`` read from ``path``."""
    top = _Table(path, "", data)
    name = top.string("name", required=True, pattern=_NAME_RE)
    description = top.string("description", required=True)
    aircraft = top.string("aircraft", DEFAULT_AIRCRAFT, pattern=_NAME_RE)
    seed = top.integer("seed", required=True, **BOUNDS["seed"].schema())
    control_hz = top.number("control_hz", 50.0, **BOUNDS["control_hz"].schema())
    tags: tuple[str, ...] = ()
    if top.has("tags"):
        raw = top.raw("tags")
        if not isinstance(raw, list) or not all(isinstance(x, str) and _NAME_RE.match(x) for x in raw):
            top.fail("tags", "a list of strings (letters, digits, _ . -)", raw)
        tags = tuple(raw)

    ini = top.table("initial", required=True)
    initial = InitialConditions(
        airspeed_kt=ini.number("airspeed_kt", required=True, **BOUNDS["airspeed_kt"].schema()),
        altitude_ft=ini.number("altitude_ft", required=True, **BOUNDS["altitude_ft"].schema()),
        heading_deg=ini.number("heading_deg", 0.0, **BOUNDS["heading_deg"].schema()),
    )
    ini.finish(("airspeed_kt", "altitude_ft", "heading_deg"))

    tt = top.table("turn", required=True)
    dpsi = tt.number("heading_change_deg", required=True, **BOUNDS["heading_change_deg"].schema())
    if dpsi == 0:
        tt.fail("heading_change_deg", "a number in (-180, 180] other than 0", dpsi)
    tt.finish(("heading_change_deg",))

    wt = top.table("weights")
    weights = None if wt is None else _weights(path, wt)

    et = top.table("environment")
    env = Environment()
    if et is not None:
        env = Environment(
            wind_kt=et.number("wind_kt", 0.0, **BOUNDS["wind_kt"].schema()),
            wind_from_deg=et.number("wind_from_deg", 0.0, **BOUNDS["wind_from_deg"].schema()),
            turbulence=et.string("turbulence", "none", choices=TURBULENCE_LEVELS),
        )
        et.finish(("wind_kt", "wind_from_deg", "turbulence"))

    st = top.table("sensors")
    sensors = {} if st is None else _sensors(st, known_sensor_keys)

    lt = top.table("link")
    link = LinkConditions()
    if lt is not None:
        link = LinkConditions(
            loss_pct=lt.number("loss_pct", 0.0, **BOUNDS["loss_pct"].schema()),
            latency_ms=lt.number("latency_ms", 0.0, **BOUNDS["latency_ms"].schema()),
            jitter_ms=lt.number("jitter_ms", 0.0, **BOUNDS["jitter_ms"].schema()),
        )
        lt.finish(("loss_pct", "latency_ms", "jitter_ms"))

    mt = top.table("monte_carlo")
    mc = None if mt is None else _monte_carlo(mt)

    xt = top.table("expect")
    expect = Expectations() if xt is None else _expectations(path, xt)
    top.finish(_TOP_KEYS)
    return Scenario(name=name, description=description, path=path, aircraft=aircraft, seed=seed,
                    control_hz=control_hz, tags=tags, initial=initial, turn=TurnSpec(dpsi), weights=weights,
                    environment=env, sensors=sensors, link=link, monte_carlo=mc, expect=expect)


# --------------------------------------------------------------------------- public loaders


def load_scenario(path: str | Path, known_sensor_keys: Iterable[str] | None = None) -> Scenario:
    """Load and validate one scenario file.

    Parameters
    ----------
    path : scenario TOML file.
    known_sensor_keys : if given, every ``[sensors]`` key must be one of these.

    Raises
    ------
    ScenarioError
        One line naming the file, the dotted key and what was expected.
    """
    p = Path(path).resolve()
    known = None if known_sensor_keys is None else frozenset(known_sensor_keys)
    return parse_scenario(p, _read_toml(p), known)


def load_suite(paths_or_dirs: str | Path | Iterable[str | Path], filter_pattern: str | None = None, *,
               tag: str | None = None, known_sensor_keys: Iterable[str] | None = None) -> list[Scenario]:
    """Load scenario files and every ``*.toml`` directly inside given directories (not sub-directories).

    ``filter_pattern`` is an fnmatch pattern on scenario names (``"*left*"``);
    ``tag`` keeps only scenarios carrying that tag. Result is in path order
    (directories sorted by file name). Two scenarios with the same name raise
    :class:`ScenarioError`.
    """
    items = [paths_or_dirs] if isinstance(paths_or_dirs, (str, Path)) else list(paths_or_dirs)
    files: list[Path] = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            files.extend(sorted(p.glob("*.toml")))
        elif p.is_file():
            files.append(p)
        else:
            raise ScenarioError(f"{p}: expected a scenario file or directory, got a path that does not exist")
    out: list[Scenario] = []
    seen: dict[str, Path] = {}
    for f in files:
        sc = load_scenario(f, known_sensor_keys)
        if sc.name in seen:
            raise ScenarioError(f"{sc.path}: name: expected a name unique in the suite, got {sc.name!r} (also in {seen[sc.name]})")
        seen[sc.name] = sc.path
        if filter_pattern is not None and not fnmatch.fnmatchcase(sc.name, filter_pattern):
            continue
        if tag is not None and tag not in sc.tags:
            continue
        out.append(sc)
    return out
