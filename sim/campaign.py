"""Campaign files (YAML): many simulated flights whose imperfections, gains and seeds are drawn.

Format (see docs/campaigns.md)::

    name: robustness                # optional (default: the file's stem)
    flights:                        # one or more, flown by equal shares of the runs
      - helix4                      # an experiment: its preset structure and trajectory
      - {experiment: rect5, pitch: -5}
      - {structure: my.yaml, trajectory: "circle:z=1,radius=0.5,period=8", duration: 12, name: mine}
    duration: 10                    # s of flight (default: the experiment's, else 20)
    runs: 200                       # in all
    sampling_seed: 0                # the draws below (default 0)
    imperfections: default          # or ideal: what every run starts from
    set: {mocap_latency_us: 20000}  # fixed for every run: Imperfections fields, gains, seed
    vary:                           # drawn for every run
      rotor_thrust_error: {uniform: [0, 0.05]}
      ki: {choice: [0, 3]}
      seed: {integers: [0, 1000000]}  # default: the run's index
    design: random                  # or one-at-a-time: each run draws one quantity, the rest at baseline
    metrics: [pos_rmse_m, att_rmse_deg]  # the table's and plots' metrics; the first ranks the worst runs
    group_by: [ki]                  # choice quantities the plots and the report split the flights by
    worst: 10                       # how many worst runs the report lists
    run_timeout: 300                # s of wall clock a run may take (default 60 + 10 x its duration)

Runs are dealt in turn to the campaign's cells: every flight, times every combination of the
``group_by`` values, times (one-at-a-time) every other varied quantity; so run i is in cell
i % cells, and each cell gets an equal share. Each run's draw of each quantity comes from its own
generator, seeded by (sampling_seed, run index, the quantity's name): more runs leave every
earlier run as it was, so a grown campaign recomputes nothing it already has.
"""

from __future__ import annotations

import functools
import math
import shlex
import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from hmodquad.control import Gains
from hmodquad.presets import preset_names, preset_structure, preset_trajectory
from hmodquad.structure import StructureSpec
from hmodquad.structure_file import StructureFileError, build_from_spec, load_structure_file
from hmodquad.trajectory import Trajectory, TrajectoryError
from hmodquad.trajectory_spec import parse_trajectory_spec, require_dof

from . import overrides as O
from .campaign_run import RunSpec
from .world import Imperfections

EXPERIMENTS = {"helix4": 20.0, "rect5": 22.0, "rect6": 22.0}  # hmodquad sim's default durations, s
METRICS = ("pos_rmse_m", "pos_max_m", "att_rmse_deg", "saturation_fraction",
           "clock_skew_p50_us", "clock_skew_p99_us", "clock_host_offset_p99_us",
           "realtime_factor", "flight_realtime_factor", "simulated_s", "wall_s")  # fmt: skip
DEFAULT_METRICS = ("pos_rmse_m", "pos_max_m", "att_rmse_deg", "saturation_fraction")
TOP_KEYS = ("name", "flights", "duration", "runs", "sampling_seed", "imperfections", "set", "vary", "design",
            "metrics", "group_by", "worst", "run_timeout")  # fmt: skip
DESIGNS = ("random", "one-at-a-time")
FLIGHT_KEYS = ("name", "experiment", "pitch", "structure", "trajectory", "duration")
DISTRIBUTIONS = ("uniform", "loguniform", "normal", "choice", "integers")
MAX_RUNS = 100_000  # each planned run is a few kB in the client
# A run's default wall-clock limit: 60 s (the setup, a loaded machine) + 10 s per simulated second. A flight
# runs several times faster than real time on one core, so only a run that is stuck or pathological reaches it.
TIMEOUT_BASE_S, TIMEOUT_PER_SIMULATED_S = 60.0, 10.0
MAX_TIMEOUT_S = 7 * 86400.0


class CampaignFileError(ValueError):
    """A campaign file is wrong; the message names the file and the field."""

    def __init__(self, source: str, field: str, message: str) -> None:
        self.source, self.field = source, field
        super().__init__(f"{source}: {field}: {message}" if field else f"{source}: {message}")


def _kind(value: Any) -> str:
    if isinstance(value, list):
        return f"a list of {len(value)}"
    if value is None:
        return "nothing"
    return f"{type(value).__name__} {value!r}"


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


@dataclass(frozen=True)
class Distribution:
    """How one quantity is drawn: uniform, loguniform, normal (clipped), choice or integers."""

    kind: str
    args: tuple[float, ...]
    clip: tuple[float, float] | None = None
    integer: bool = False  # the quantity takes integers: continuous draws are rounded

    def sample(self, rng: np.random.Generator) -> float | int:
        a = self.args
        if self.kind == "uniform":
            x = float(rng.uniform(a[0], a[1]))
        elif self.kind == "loguniform":
            x = float(math.exp(rng.uniform(math.log(a[0]), math.log(a[1]))))
        elif self.kind == "normal":
            x = float(rng.normal(a[0], a[1]))
            if self.clip is not None:
                x = min(max(x, self.clip[0]), self.clip[1])
        elif self.kind == "choice":
            x = a[int(rng.integers(len(a)))]
        else:  # integers, both ends included
            return int(rng.integers(int(a[0]), int(a[1]), endpoint=True))
        return int(round(x)) if self.integer else x

    def support(self) -> tuple[float, float]:
        """The least and greatest value a draw can take."""
        if self.kind == "normal":
            return self.clip if self.clip is not None else (-math.inf, math.inf)
        if self.kind == "choice":
            return (min(self.args), max(self.args))
        return (self.args[0], self.args[1])

    @property
    def categorical(self) -> bool:
        return self.kind == "choice"


@dataclass(frozen=True)
class Flight:
    """What one run flies: a structure, a trajectory, for how long, and how to say it to hmodquad sim."""

    label: str
    spec: StructureSpec
    trajectory: Trajectory
    duration_s: float
    sim_args: tuple[str, ...]  # hmodquad sim's arguments naming this flight (without the world's)


@dataclass(frozen=True)
class Campaign:
    name: str
    source: str
    flights: tuple[Flight, ...]
    runs: int
    sampling_seed: int
    ideal: bool  # the base imperfections: Imperfections.ideal() instead of the defaults
    fixed: Mapping[str, float | int]  # set:
    vary: Mapping[str, Distribution]
    metrics: tuple[str, ...]
    group_by: tuple[str, ...]
    worst: int
    design: str = "random"
    run_timeout_s: float | None = None  # None: TIMEOUT_BASE_S + TIMEOUT_PER_SIMULATED_S x the run's duration

    def timeout_for(self, duration_s: float) -> float:
        """The wall-clock seconds a run of this simulated duration may take before it is stopped."""
        if self.run_timeout_s is not None:
            return self.run_timeout_s
        return TIMEOUT_BASE_S + TIMEOUT_PER_SIMULATED_S * duration_s

    def swept(self) -> tuple[str, ...]:
        """The quantities a run draws (not the seed, not the grouping ones)."""
        return tuple(q for q in self.vary if q != "seed" and q not in self.group_by)

    @functools.cached_property
    def cells(self) -> list[tuple[int, tuple[float, ...], str]]:
        """The campaign's strata: (flight, grouping values, the one quantity drawn or "all"); run i is in
        cell i % len(cells), so flights and groups get equal shares of the runs."""
        groups: list[tuple[float, ...]] = [()]
        for g in self.group_by:
            groups = [(*values, v) for values in groups for v in self.vary[g].args]
        varied = self.swept() if self.design == "one-at-a-time" and self.swept() else ("all",)
        return [(f, values, q) for q in varied for values in groups for f in range(len(self.flights))]

    def draws(self, index: int) -> tuple[dict[str, float | int], str]:
        """Run `index`'s values of the quantities it varies (each from its own generator), and which
        quantity it sweeps ("all" in a random design)."""
        cells = self.cells
        _, group_values, varied = cells[index % len(cells)]
        out: dict[str, float | int] = {g: O.check(g, v) for g, v in zip(self.group_by, group_values)}
        for name, dist in self.vary.items():
            if name in self.group_by or (varied != "all" and name != varied and name != "seed"):
                continue
            rng = np.random.default_rng([self.sampling_seed, index, zlib.crc32(name.encode())])
            out[name] = O.check(name, dist.sample(rng))
        return out, varied

    def baseline(self, name: str, base: Imperfections) -> float:
        """What a quantity is in a run that does not draw it: set:, else the base world or default gains."""
        if name in self.fixed:
            return float(self.fixed[name])
        if O.is_gain(name):
            vector, _, axis = name.partition("_")
            values = getattr(Gains.default(), vector)
            if axis:
                return float(values[O.AXES.index(axis)])
            return float(values[0]) if len(set(values)) == 1 else math.nan
        return float(getattr(base, name))

    def plan(self) -> list[RunSpec]:
        """Every run of the campaign, in order, fully determined."""
        base = Imperfections.ideal() if self.ideal else Imperfections()
        cells = self.cells
        runs = []
        for index in range(self.runs):
            flight = self.flights[cells[index % len(cells)][0]]
            drawn, varied = self.draws(index)
            values = {**self.fixed, **drawn}
            seed = int(values.get("seed", index))
            imperfections = O.apply_imperfections(base, values)
            gain_values = {k: v for k, v in values.items() if O.is_gain(k)}
            try:
                gains = O.apply_gains(Gains.default(), gain_values) if gain_values else None
            except O.OverrideError as e:  # a set the core refuses (a bound across gains): the run, and why
                field = "vary" if any(O.is_gain(k) for k in drawn) else "set"
                raise CampaignFileError(self.source, field, f"run {index}: {e}") from None
            shown = {k: drawn[k] if k in drawn else self.baseline(k, base) for k in self.vary if k != "seed"}
            runs.append(RunSpec(index=index, flight=flight.label, spec=flight.spec, trajectory=flight.trajectory,
                                duration_s=flight.duration_s, seed=seed, imperfections=imperfections, gains=gains,
                                values=shown, replay=self._replay(flight, seed, values), varied=varied))  # fmt: skip
        return runs

    def _replay(self, flight: Flight, seed: int, values: Mapping[str, float | int]) -> str:
        """The hmodquad sim command that flies this run alone."""
        argv = ["hmodquad", "sim", *flight.sim_args, "--duration", O.format_value(flight.duration_s), "--seed", str(seed)]
        if self.ideal:
            argv.append("--ideal")
        for name in sorted(k for k in values if not O.is_gain(k) and k != "seed"):
            argv += ["--set", f"{name}={O.format_value(values[name])}"]
        for name in sorted((k for k in values if O.is_gain(k)), key=lambda n: ("_" in n, n)):
            argv += ["--gain", f"{name}={O.format_value(values[name])}"]
        return shlex.join(argv)


class _Reader:
    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, field: str, message: str) -> CampaignFileError:
        return CampaignFileError(self.source, field, message)

    def mapping(self, value: Any, field: str, allowed: tuple[str, ...] | None) -> Mapping[str, Any]:
        if not isinstance(value, Mapping):
            raise self.fail(field, f"expected a mapping, got {_kind(value)}")
        for key in value:
            if not isinstance(key, str):
                raise self.fail(field, f"keys are names, got {_kind(key)}")
            if allowed is not None and key not in allowed:
                raise self.fail(f"{field}.{key}" if field else key, f"unknown key; allowed: {', '.join(allowed)}")
        return value

    def number(self, value: Any, field: str) -> float:
        if not _is_number(value):
            raise self.fail(field, f"expected a number, got {_kind(value)}")
        if not math.isfinite(value):
            raise self.fail(field, "must be finite")
        return float(value)

    def integer(self, value: Any, field: str, low: int, high: int) -> int:
        if not _is_number(value) or not float(value).is_integer():
            raise self.fail(field, f"expected an integer, got {_kind(value)}")
        if not low <= value <= high:
            raise self.fail(field, f"must be in [{low}, {high}], got {value}")
        return int(value)

    def names(self, value: Any, field: str) -> tuple[str, ...]:
        if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
            raise self.fail(field, f"expected a non-empty list of names, got {_kind(value)}")
        if len(set(value)) != len(value):
            raise self.fail(field, "a name is given twice")
        return tuple(value)


def _distribution(r: _Reader, raw: Any, field: str, name: str) -> Distribution:
    try:
        d = O.domain(name)
    except O.OverrideError as e:
        raise r.fail(field, str(e)) from None
    if _is_number(raw):
        raise r.fail(field, "a constant belongs in set:, not vary:")
    m = r.mapping(raw, field, DISTRIBUTIONS + ("clip",))
    kinds = [k for k in m if k in DISTRIBUTIONS]
    if len(kinds) != 1:
        raise r.fail(field, f"give exactly one distribution: {', '.join(DISTRIBUTIONS)}")
    kind = kinds[0]
    at = f"{field}.{kind}"
    args = m[kind]
    if "clip" in m and kind != "normal":
        raise r.fail(f"{field}.clip", "only a normal distribution takes clip")
    if kind == "choice":
        if not isinstance(args, list) or len(args) < 2:
            raise r.fail(at, f"expected a list of at least 2 values, got {_kind(args)}")
        values = tuple(r.number(v, f"{at}[{i}]") for i, v in enumerate(args))
        for i, v in enumerate(values):
            if not d.contains(v):
                raise r.fail(f"{at}[{i}]", f"{name} must be {d.describe()}{', an integer' if d.integer else ''}, got {v:g}")
        if len(set(values)) != len(values):
            raise r.fail(at, "a value is given twice")
        return Distribution(kind, values, integer=d.integer)
    if not isinstance(args, list) or len(args) != 2:
        hint = "[mean, std]" if kind == "normal" else "[low, high]"
        raise r.fail(at, f"expected {hint}, got {_kind(args)}")
    a, b = r.number(args[0], f"{at}[0]"), r.number(args[1], f"{at}[1]")
    clip = None
    if kind == "normal":
        if not b > 0:
            raise r.fail(f"{at}[1]", f"the standard deviation must be > 0, got {b:g}")
        if "clip" in m:
            c = m["clip"]
            if not isinstance(c, list) or len(c) != 2:
                raise r.fail(f"{field}.clip", f"expected [low, high], got {_kind(c)}")
            clip = (r.number(c[0], f"{field}.clip[0]"), r.number(c[1], f"{field}.clip[1]"))
            if not clip[0] < clip[1]:
                raise r.fail(f"{field}.clip", f"low must be below high, got [{clip[0]:g}, {clip[1]:g}]")
        elif math.isfinite(d.low) or math.isfinite(d.high):
            raise r.fail(field, f"a normal distribution is unbounded and {name} must be {d.describe()}: give clip: [low, high]")
        support = clip if clip is not None else (-math.inf, math.inf)
        where = f"{field}.clip"
    else:
        if not a < b:
            raise r.fail(at, f"low must be below high, got [{a:g}, {b:g}]")
        if kind == "loguniform" and not a > 0:
            raise r.fail(f"{at}[0]", f"a loguniform distribution needs low > 0, got {a:g}")
        if kind == "integers" and not (a.is_integer() and b.is_integer()):
            raise r.fail(at, f"integers takes integer bounds, got [{a:g}, {b:g}]")
        if kind == "integers" and not d.integer:
            raise r.fail(at, f"{name} is a real number: use uniform")
        support = (a, b)
        where = at
    for end in support:
        if math.isfinite(end) and not d.contains(round(end) if d.integer else end):
            raise r.fail(where, f"{name} must be {d.describe()}, and this range reaches {end:g}")
    return Distribution(kind, (a, b), clip=clip, integer=d.integer)


def _flight(r: _Reader, raw: Any, field: str, default_duration: float | None, base: Path) -> Flight:
    if isinstance(raw, str):
        raw = {"experiment": raw}
    m = r.mapping(raw, field, FLIGHT_KEYS)
    duration = default_duration
    if "duration" in m:
        duration = r.number(m["duration"], f"{field}.duration")
    if "experiment" in m:
        name = m["experiment"]
        if "structure" in m or "trajectory" in m:
            raise r.fail(field, "give an experiment, or structure and trajectory, not both")
        if name not in EXPERIMENTS:
            raise r.fail(f"{field}.experiment", f"expected one of {', '.join(EXPERIMENTS)}, got {_kind(name)}")
        pitch = r.number(m["pitch"], f"{field}.pitch") if "pitch" in m else 0.0
        if pitch and name != "rect5":
            raise r.fail(f"{field}.pitch", f"pitch is rect5's pitch reference; {name} takes none")
        spec, trajectory = preset_structure(name), preset_trajectory(name, pitch)
        label = name + (f" pitch {pitch:g}" if pitch else "")
        sim_args: tuple[str, ...] = (name, "--pitch", O.format_value(pitch)) if pitch else (name,)
        duration = EXPERIMENTS[name] if duration is None else duration
    else:
        for key in ("structure", "trajectory"):
            if key not in m:
                raise r.fail(f"{field}.{key}", "missing: a flight is an experiment, or a structure and a trajectory")
            if not isinstance(m[key], str) or not m[key]:
                raise r.fail(f"{field}.{key}", f"expected a string, got {_kind(m[key])}")
        if "pitch" in m:
            raise r.fail(f"{field}.pitch", "put pitch= in the trajectory instead")
        where = m["structure"]
        if where in preset_names():
            spec, shown = preset_structure(where), where
        else:
            path = Path(where) if Path(where).is_absolute() else base / where
            if not path.is_file():
                raise r.fail(f"{field}.structure", f"{where!r} is neither a preset ({', '.join(preset_names())}) nor a file")
            try:
                spec = load_structure_file(path)
            except StructureFileError as e:
                raise r.fail(f"{field}.structure", str(e)) from None
            shown = _shown_path(path)
        try:
            trajectory = parse_trajectory_spec(m["trajectory"])
        except TrajectoryError as e:
            raise r.fail(f"{field}.trajectory", str(e)) from None
        label = f"{spec.name} {m['trajectory'].split(':')[0]}"
        sim_args = ("--structure", shown, "--trajectory", m["trajectory"])
        duration = 20.0 if duration is None else duration
    try:
        structure = build_from_spec(spec, spec.name)
        require_dof(trajectory, structure.dof)
    except (StructureFileError, TrajectoryError) as e:
        raise r.fail(field, str(e)) from None
    if not duration > 1.0:
        raise r.fail(f"{field}.duration" if "duration" in m else "duration",
                     f"must be more than 1 s (metrics start after 1 s), got {duration:g}")  # fmt: skip
    if "name" in m:
        if not isinstance(m["name"], str) or not m["name"]:
            raise r.fail(f"{field}.name", f"expected a non-empty string, got {_kind(m['name'])}")
        label = m["name"]
    return Flight(label, spec, trajectory, duration, sim_args)


def _shown_path(path: Path) -> str:
    """A structure file as the replay command names it: relative to here when it is below here."""
    resolved = path.resolve()
    try:
        return str(resolved.relative_to(Path.cwd()))
    except ValueError:
        return str(resolved)


def parse_campaign(data: Any, source: str, base: Path | None = None) -> Campaign:
    """Turn parsed YAML into a Campaign, or raise CampaignFileError naming the field."""
    r = _Reader(source)
    base = Path(source).parent if base is None else base
    top = r.mapping(data, "", TOP_KEYS)
    name = top.get("name", Path(source).stem)
    if not isinstance(name, str) or not name or "/" in name or name in (".", ".."):
        raise r.fail("name", f"expected a non-empty string without '/', got {_kind(name)}")
    duration = r.number(top["duration"], "duration") if "duration" in top else None
    if "flights" not in top:
        raise r.fail("flights", "missing: at least one experiment, or structure and trajectory")
    raw_flights = top["flights"]
    if not isinstance(raw_flights, list) or not raw_flights:
        raise r.fail("flights", f"expected a non-empty list, got {_kind(raw_flights)}")
    flights = tuple(_flight(r, f, f"flights[{i}]", duration, base) for i, f in enumerate(raw_flights))
    labels = [f.label for f in flights]
    for i, label in enumerate(labels):
        if labels.index(label) != i:
            raise r.fail(f"flights[{i}]", f"two flights are both called {label!r}: give each a name")
    if "runs" not in top:
        raise r.fail("runs", "missing: how many runs in all")
    runs = r.integer(top["runs"], "runs", 1, MAX_RUNS)
    sampling_seed = r.integer(top.get("sampling_seed", 0), "sampling_seed", 0, 2**63 - 1)
    base_imp = top.get("imperfections", "default")
    if base_imp not in ("default", "ideal"):
        raise r.fail("imperfections", f"expected default or ideal, got {_kind(base_imp)}")

    fixed: dict[str, float | int] = {}
    for key, value in r.mapping(top.get("set", {}), "set", None).items():
        try:
            O.domain(key)
            if not _is_number(value):
                raise O.OverrideError(f"expected a number, got {_kind(value)}")
            fixed[key] = O.check(key, value)
        except O.OverrideError as e:
            raise r.fail(f"set.{key}", str(e).removeprefix(f"{key}: ")) from None
    vary: dict[str, Distribution] = {}
    for key, raw in r.mapping(top.get("vary", {}), "vary", None).items():
        if key in fixed:
            raise r.fail(f"vary.{key}", "also in set: give it in one place")
        vary[key] = _distribution(r, raw, f"vary.{key}", key)
    metrics = r.names(top["metrics"], "metrics") if "metrics" in top else DEFAULT_METRICS
    for i, metric in enumerate(metrics):
        if metric not in METRICS:
            raise r.fail(f"metrics[{i}]", f"unknown metric {metric!r}; known: {', '.join(METRICS)}")
    group_by = r.names(top["group_by"], "group_by") if "group_by" in top else ()
    for i, g in enumerate(group_by):
        if g not in vary or not vary[g].categorical:
            raise r.fail(f"group_by[{i}]", f"{g!r} is not a quantity drawn by choice: in vary:")
        if len(vary[g].args) > 8:
            raise r.fail(f"group_by[{i}]", f"{g!r} has {len(vary[g].args)} values; at most 8 make readable groups")
    worst = r.integer(top.get("worst", 10), "worst", 0, 1000)
    design = top.get("design", "random")
    if design not in DESIGNS:
        raise r.fail("design", f"expected {' or '.join(DESIGNS)}, got {_kind(design)}")
    run_timeout = None
    if "run_timeout" in top:
        run_timeout = r.number(top["run_timeout"], "run_timeout")
        if not 0 < run_timeout <= MAX_TIMEOUT_S:
            raise r.fail("run_timeout", f"must be in (0, {MAX_TIMEOUT_S:g}] s, got {run_timeout:g}")
    return Campaign(name, source, flights, runs, sampling_seed, base_imp == "ideal", fixed, vary, metrics, group_by,
                    worst, design, run_timeout)  # fmt: skip


def load_campaign(path: str | Path) -> Campaign:
    """Read and validate a campaign file."""
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as e:
        raise CampaignFileError(source, "", f"cannot read: {e.strerror or e}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        raise CampaignFileError(source, "", f"YAML syntax error: {where}{getattr(e, 'problem', None) or e}") from None
    return parse_campaign(data, source)
