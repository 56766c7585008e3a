"""The named choices the kernels branch on, with one source each: integrator, force path, precision, shape kind,
status.

Contract. Each is an `IntEnum`; numba compiles a comparison with a member (`mode == Integrator.VERLET`) to a
constant, so kernels branch on names, not literals. The user-facing spelling of a member is its lower-case name
(`Integrator.SYMPLECTIC_EULER` is "symplectic_euler"): `Params`, the CLI and the chart take their choices from
`names(Integrator)`, and `code(Integrator, "verlet")` turns a spelling back into the member.
"""

from __future__ import annotations

from enum import IntEnum


class Integrator(IntEnum):
    """Time integration methods (sim.integrators gives each one's equations)."""
    EULER = 0
    SYMPLECTIC_EULER = 1
    VERLET = 2
    RK4 = 3


class ForcePath(IntEnum):
    """How pair forces are found: all pairs (small N), the seed's cell list sorted every evaluation, or the
    Verlet neighbour list (sim.neighbors)."""
    BRUTE = 0
    CELLS = 1
    NEIGHBOR_LIST = 2


class Precision(IntEnum):
    """How the neighbour list's pair kernel computes a pair's force: all in float64, or the law in float32 on
    separations taken in float64 and narrowed (exact to float32's relative precision in any box), the sums into
    float64 (sim.neighbors)."""
    FLOAT64 = 0
    MIXED = 1


class ShapeKind(IntEnum):
    """The row kinds of the packed obstacle table (sim.shapes.pack_shapes)."""
    PLANE = 0
    RECT = 1


class StepStatus(IntEnum):
    """How a `step` call ended: every step done, or stopped at a bad particle (sim.simulation.BlowUp)."""
    OK = 0
    BLOWUP = 1


def names(kind) -> tuple[str, ...]:
    """The user-facing spellings of an enum's members, in code order."""
    return tuple(member.name.lower() for member in kind)


def code(kind, name: str):
    """The member of `kind` spelled `name` (see `names`); KeyError for an unknown name."""
    return kind[name.upper()]
