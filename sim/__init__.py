"""particle-lab's physics core: numpy and numba only (never a GUI, never Rerun).

Public API: `Params`, `Simulation`, `BlowUp`, the obstacles `Shape2D`, `Plane2D`, `Rect`, `handle_collision`,
the typed results (`StepStats`, `EnergyTerms`, `CollisionEvents`, `Grid`), the pair law (`PairLaw`,
`pair_law`) and the named choices (`Integrator`, `ForcePath`). See each module's docstring for its contract;
README.md's "Layout" says which module does what.
"""

from .kernel_cache import use_source_keyed_cache

use_source_keyed_cache()  # before any kernel is defined (see sim.kernel_cache)

from .codes import ForcePath, Integrator  # noqa: E402 (after the cache is chosen)
from .collision import CollisionEvents, handle_collision, handle_collision_reference
from .forces import PairLaw, pair_law
from .guard import BlowUp
from .ledger import EnergyTerms, StepStats
from .params import INTEGRATORS, LIVE_FIELDS, PRECISIONS, RESTART_FIELDS, Params, default_spacing
from .partition import Grid
from .shapes import Plane2D, Rect, Shape2D
from .simulation import FORCE_PATHS, Simulation

__all__ = ["Params", "Simulation", "BlowUp", "Shape2D", "Plane2D", "Rect", "handle_collision",
           "handle_collision_reference", "INTEGRATORS", "PRECISIONS", "LIVE_FIELDS", "RESTART_FIELDS",
           "default_spacing",
           "StepStats", "EnergyTerms", "CollisionEvents", "Grid", "PairLaw", "pair_law", "Integrator", "ForcePath",
           "FORCE_PATHS"]
