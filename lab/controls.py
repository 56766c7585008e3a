"""What the panel's controls mean, apart from Dear PyGui: parsing, validation, live fields and pending edits.

Contract. `Controls(sim)` holds the edits a person makes. `edit(field, text)` parses the text for that field,
validates it with `Params` (so the message names the field and its allowed range), and either applies it at once
(time step, gravity, show partition, friction, the spring and the heat bath: `sim.params.LIVE_FIELDS`) or keeps it
pending until a restart. It returns `(ok, message)`; on a bad value nothing changes, the old value stays in force and in
`text_of(field)`; `tooltip(field)` is its meaning, unit, range and when it applies. `desired` is the params in force with the pending edits: what a restart uses (the panel's model
starts a new simulation with them, and a new Controls for it).
"""

from __future__ import annotations

from sim import LIVE_FIELDS, Params, Simulation

HEAT_BATH_FIELDS = ("thermostat_target", "thermostat_tau")  # numeric, live; the panel shows them with the bath
NUMERIC_FIELDS = ("lambda_", "r0", "force_limit", "gravity", "friction", "spring_k", "spring_damping",
                  "spring_rest_length", "grid_size", "dt") + HEAT_BATH_FIELDS
BOOL_FIELDS = ("gravity_on", "boundary_on", "obstacles_on", "show_partition", "thermostat_on")
CHOICE_FIELDS = ("integrator", "precision")  # a combo each: a name from Params' choices
LABELS = {
    "lambda_": "lambda", "r0": "r0", "force_limit": "force limit", "gravity": "gravity constant",
    "friction": "friction", "spring_k": "spring stiffness", "spring_damping": "spring damping",
    "spring_rest_length": "spring natural length", "grid_size": "grid size", "dt": "time step",
    "gravity_on": "Add Gravity", "boundary_on": "Add boundary", "obstacles_on": "Add obstacles",
    "show_partition": "Show partition", "integrator": "integrator", "precision": "precision",
    "thermostat_on": "Heat bath",
    "thermostat_target": "bath temperature", "thermostat_tau": "bath time constant",
}


def tooltip(field: str) -> str:
    """What a field's tooltip says: its meaning, unit, range and when it applies (from Params' metadata)."""
    m = Params.describe(field)
    lines = [m["doc"]]
    if m.get("unit"):
        lines.append(f"unit: {m['unit']}")
    if field not in BOOL_FIELDS:  # a checkbox's range goes without saying
        lines.append(m["range"][0].upper() + m["range"][1:])
    lines.append("Applies at once." if field in LIVE_FIELDS else "Applies on Restart.")
    return "\n".join(lines)


def parse(field: str, text):
    """The value typed for `field`; raises ValueError with a message naming the field."""
    if field in BOOL_FIELDS:
        if isinstance(text, bool):
            return text
        raise ValueError(f"{field} = {text!r}: must be True or False")
    if field in CHOICE_FIELDS:
        return str(text)
    raw = str(text).strip()
    if field == "r0" and raw.lower() in ("", "auto", "none"):
        return None
    try:
        value = float(raw)
    except ValueError:
        raise ValueError(f"{field} = {raw!r}: not a number; {Params.describe(field)['range']}") from None
    if field == "grid_size" and value.is_integer():
        return int(value)
    return value


class Controls:
    def __init__(self, sim: Simulation):
        self.sim = sim
        self.pending: dict = {}

    @property
    def desired(self) -> Params:
        """The params in force with the pending edits applied: what Restart will use."""
        return self.sim.params.replace(**self.pending)

    def is_live(self, field: str) -> bool:
        return field in LIVE_FIELDS

    def edit(self, field: str, text) -> tuple[bool, str]:
        try:
            value = parse(field, text)
            candidate = self.desired.replace(**{field: value})
        except ValueError as exc:
            return False, str(exc).replace("lambda_ =", "lambda =")
        if self.is_live(field):
            # Only this field: the pending restart-only edits stay pending (apply_live refuses them).
            self.sim.apply_live(self.sim.params.replace(**{field: getattr(candidate, field)}))
            return True, ""
        if getattr(self.sim.params, field) == getattr(candidate, field):
            self.pending.pop(field, None)
            return True, ""
        self.pending[field] = getattr(candidate, field)
        return True, "pending: applies on Restart"

    def text_of(self, field: str) -> str:
        value = getattr(self.desired, field)
        if field == "r0" and value is None:
            return "auto"
        if isinstance(value, float):
            return f"{value:g}"
        return str(value)
