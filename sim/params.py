"""The 14 attributes of the seed's particle system, plus the integrator, the heat bath and the pair kernel's
precision, validated where they enter.

Contract: a `Params` is immutable and always valid. Constructing one with a bad value (NaN, inf, a value outside
its range, a wrong type, an unknown integrator) raises `ValueError` whose message names the field and its
allowed range, e.g. ``dt = -1: must be a finite number in (0, 0.01]``. `Params()` is the seed's demo (section G):
a 3x3 grid with gravity, boundary and obstacles on.

Units: the box is the unit square [0, 1]^2 (length unit), particles have unit mass, time is in seconds of
simulated time. Energies are in mass * length^2 / s^2.

Which fields apply when (seed section I): `dt`, `gravity_on`, `gravity` and `show_partition` apply at once to a
running simulation; `friction`, `spring_k`, `spring_damping`, `spring_rest_length`, the heat bath
(`thermostat_on`, `thermostat_target`, `thermostat_tau`) and `precision` are also safe to apply live (they change
no array shape and no initial condition). Everything else (`lambda_`, `r0`, `force_limit`, `boundary_on`,
`obstacles_on`, `grid_size`, `integrator`, `seed`) applies on restart. `LIVE_FIELDS` and `RESTART_FIELDS` say so
for the panel.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass, field, fields

from .codes import Integrator, Precision, names

INTEGRATORS = names(Integrator)
PRECISIONS = names(Precision)

# 2000 x 2000 = 4M particles needs roughly 1 GB of state and work arrays; more is not a lab on a 24 GiB laptop.
MAX_GRID_SIZE = 2000
MAX_DT = 0.01


def default_spacing(grid_size: int) -> float:
    """The initial grid spacing r0 for an n x n block: the block spans at most half the box width (so it fits in
    the upper half of the box for every n), and never more than 0.08 so a small demo block stays small."""
    return min(0.08, 0.5 / max(grid_size - 1, 1))


_NUMBER_DEFAULTS = dict(lo_open=False, hi_open=False, doc="", unit="", when="restart", allow_none=False)


def _number_field(default, lo, hi, integer=False, **meta):
    """A numeric field in [lo, hi]; `meta` overrides _NUMBER_DEFAULTS (open ends, doc, unit, when, None allowed)."""
    unknown = set(meta) - set(_NUMBER_DEFAULTS)
    if unknown:
        raise TypeError(f"unknown field metadata: {sorted(unknown)}")
    return field(default=default, metadata=dict(_NUMBER_DEFAULTS, **meta, kind="int" if integer else "float",
                                                lo=lo, hi=hi))


def _bool_field(default, doc, when="restart"):
    return field(default=default, metadata=dict(kind="bool", doc=doc, when=when))


def _range_text(m) -> str:
    kind = "an integer" if m["kind"] == "int" else "a finite number"
    left = "(" if m["lo_open"] else "["
    right = ")" if m["hi_open"] else "]"
    lo, hi = (f"{int(m['lo'])}", f"{int(m['hi'])}") if m["kind"] == "int" else (f"{m['lo']:g}", f"{m['hi']:g}")
    text = f"must be {kind} in {left}{lo}, {hi}{right}"
    if m.get("allow_none"):
        text += " or None (auto)"
    return text


@dataclass(frozen=True)
class Params:
    """The attributes of one run. Every field is validated in `__post_init__`; see the module docstring for
    units and for which fields apply live."""

    lambda_: float = _number_field(
        0.1, 0.0, 1e4, unit="energy",
        doc="Depth of the pair potential well (Lennard-Jones epsilon).")
    r0: float | None = _number_field(
        None, 1e-4, 0.5, allow_none=True, unit="length",
        doc="Equilibrium pair distance and initial grid spacing; None picks the spacing that fits the block in "
            "the upper half of the box (see `default_spacing`).")
    force_limit: float = _number_field(
        1000.0, 0.0, 1e12, lo_open=True, unit="force",
        doc="Largest magnitude of one pair force; stronger pairs are clamped to it (keeps close encounters from "
            "blowing up when dt is too large).")
    gravity_on: bool = _bool_field(True, "Add gravity (-gravity in y).", when="live")
    gravity: float = _number_field(1.0, 0.0, 1e4, unit="length/s^2", when="live", doc="Gravity constant g.")
    boundary_on: bool = _bool_field(
        True, "Add boundary: ceiling y=1 and walls x=0, x=1 (the floor y=0 is always there).")
    obstacles_on: bool = _bool_field(
        True, "Add obstacles: a square on the floor and a rectangle floating in the air.")
    friction: float = _number_field(
        0.5, 0.0, 1.0, unit="1", when="live",
        doc="Collision response factor: the reversed normal velocity is multiplied by it (1 = elastic bounce, "
            "0 = the normal motion stops).")
    spring_k: float = _number_field(
        200.0, 0.0, 1e8, unit="force/length", when="live",
        doc="Stiffness of the drag spring between a picked particle and the cursor.")
    spring_damping: float = _number_field(
        5.0, 0.0, 1e6, unit="force*s/length", when="live", doc="Damping of the drag spring (along the spring).")
    spring_rest_length: float = _number_field(
        0.0, 0.0, 2.0, unit="length", when="live", doc="Natural length of the drag spring.")
    grid_size: int = _number_field(
        3, 1, MAX_GRID_SIZE, integer=True, unit="particles per side",
        doc="n for the initial n x n block of particles.")
    dt: float = _number_field(1e-4, 0.0, MAX_DT, lo_open=True, unit="s", when="live", doc="Time step.")
    show_partition: bool = _bool_field(
        False, "Colour particles by partition cell and draw the grid.", when="live")
    integrator: str = field(default="verlet", metadata=dict(
        kind="choice", choices=INTEGRATORS, doc="Time integration method.", when="restart"))
    precision: str = field(default="float64", metadata=dict(
        kind="choice", choices=PRECISIONS, when="live",
        doc="The pair forces' arithmetic on the neighbour list (16 particles and more): float64, or mixed (the "
            "pair law in float32 on separations exact to float32's precision; positions, velocities, "
            "integration, collisions and the energy sums stay float64)."))
    thermostat_on: bool = _bool_field(
        False, "Heat bath (stochastic velocity rescaling, sim.thermostat) at thermostat_target.", when="live")
    thermostat_target: float = _number_field(
        0.01, 0.0, 1e4, unit="energy", when="live",
        doc="Temperature the heat bath holds (k_B = 1: an energy per degree of freedom).")
    thermostat_tau: float = _number_field(
        0.05, 0.0, 1e3, lo_open=True, unit="s", when="live",
        doc="Time constant of the heat bath: how fast it brings the temperature to its target.")
    seed: int = _number_field(
        0, 0, 2 ** 32 - 1, integer=True, unit="1", doc="Seed of the heat bath's random numbers (reproducible runs).")

    def __post_init__(self):
        for f in fields(self):
            value = _validate(f.name, getattr(self, f.name), f.metadata)
            object.__setattr__(self, f.name, value)  # normalised: ints stay int, numbers become float

    @property
    def spacing(self) -> float:
        """The equilibrium distance in force: `r0`, or the default spacing for this grid size when r0 is None."""
        return default_spacing(self.grid_size) if self.r0 is None else float(self.r0)

    @property
    def cutoff(self) -> float:
        """The pair-force cutoff rc = 2 r0, which is also the partition cell size (seed H)."""
        return 2.0 * self.spacing

    @property
    def n_particles(self) -> int:
        return self.grid_size * self.grid_size

    def replace(self, **changes) -> "Params":
        """A copy with `changes` applied and validated (raises ValueError like the constructor)."""
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            raise ValueError(f"unknown parameter(s): {', '.join(sorted(unknown))}")
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @staticmethod
    def describe(name: str) -> dict:
        """Metadata of one field: doc, unit, range text and whether it applies live or on restart."""
        f = {f.name: f for f in fields(Params)}[name]
        m = dict(f.metadata)
        if m["kind"] in ("int", "float"):
            m["range"] = _range_text(m)
        elif m["kind"] == "choice":
            m["range"] = "must be one of " + ", ".join(m["choices"])
        else:
            m["range"] = "must be True or False"
        return m


def _validate(name, value, m):
    kind = m["kind"]
    if kind == "bool":
        if not isinstance(value, bool):
            raise ValueError(f"{name} = {value!r}: must be True or False")
        return value
    if kind == "choice":
        if value not in m["choices"]:
            raise ValueError(f"{name} = {value!r}: must be one of {', '.join(m['choices'])}")
        return value
    if value is None and m.get("allow_none"):
        return None
    bad = isinstance(value, bool) or not isinstance(value, numbers.Real)
    if kind == "int" and not bad and not float(value).is_integer():
        bad = True
    if not bad:
        v = float(value)
        bad = (not math.isfinite(v) or v < m["lo"] or v > m["hi"]
               or (m["lo_open"] and v == m["lo"]) or (m["hi_open"] and v == m["hi"]))
    if bad:
        raise ValueError(f"{name} = {value!r}: {_range_text(m)}")
    return int(value) if kind == "int" else float(value)


FIELD_NAMES = tuple(f.name for f in fields(Params))
LIVE_FIELDS = tuple(f.name for f in fields(Params) if f.metadata.get("when") == "live")
RESTART_FIELDS = tuple(n for n in FIELD_NAMES if n not in LIVE_FIELDS)
