"""particle-lab's physics core: numpy and numba only (never a GUI, never Rerun).

Public API: `Params`, `Simulation`, `BlowUp`, the obstacles `Shape2D`, `Plane2D`, `Rect`, and
`handle_collision`. See each module's docstring for its contract.
"""

from .collision import handle_collision, handle_collision_reference
from .params import INTEGRATORS, LIVE_FIELDS, RESTART_FIELDS, Params, default_spacing
from .shapes import Plane2D, Rect, Shape2D
from .simulation import BlowUp, Simulation

__all__ = ["Params", "Simulation", "BlowUp", "Shape2D", "Plane2D", "Rect", "handle_collision",
           "handle_collision_reference", "INTEGRATORS", "LIVE_FIELDS", "RESTART_FIELDS", "default_spacing"]
