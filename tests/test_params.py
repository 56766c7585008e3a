"""Params: the seed's demo as default, every validation error names the field and its range."""

import math

import numpy as np
import pytest

from sim import INTEGRATORS, LIVE_FIELDS, RESTART_FIELDS, Params, default_spacing

FIELDS = ["lambda_", "r0", "force_limit", "gravity_on", "gravity", "boundary_on", "obstacles_on", "friction",
          "spring_k", "spring_damping", "spring_rest_length", "grid_size", "dt", "show_partition", "integrator",
          "precision", "thermostat_on", "thermostat_target", "thermostat_tau", "seed"]


def test_default_is_the_seed_demo():
    p = Params()
    assert p.grid_size == 3 and p.n_particles == 9
    assert p.gravity_on and p.boundary_on and p.obstacles_on
    assert p.integrator == "verlet"
    assert p.spacing == default_spacing(3) > 0


def test_field_names_and_the_14_attributes():
    assert list(Params().to_dict()) == FIELDS
    assert len(FIELDS) == 20  # the seed's 14 attributes, the integrator, the precision and the heat bath's four
    assert set(LIVE_FIELDS) | set(RESTART_FIELDS) == set(FIELDS)
    assert {"dt", "gravity_on", "gravity", "show_partition", "thermostat_on", "thermostat_target",
            "thermostat_tau", "precision"} <= set(LIVE_FIELDS)
    assert {"lambda_", "r0", "grid_size", "force_limit", "boundary_on", "obstacles_on", "seed"} <= set(RESTART_FIELDS)


def test_every_field_is_documented():
    for name in FIELDS:
        d = Params.describe(name)
        assert d["doc"] and d["range"] and d["when"] in ("live", "restart")


def test_spacing_fits_the_block_in_the_upper_half():
    for n in (1, 2, 3, 10, 30, 100, 316, 1000, 2000):
        s = default_spacing(n)
        assert (n - 1) * s <= 0.5 + 1e-12


BAD = [
    ("lambda_", -1.0), ("lambda_", math.nan), ("lambda_", math.inf),
    ("r0", 0.0), ("r0", -0.1), ("r0", math.nan), ("r0", 1.0),
    ("force_limit", 0.0), ("force_limit", -5.0), ("force_limit", math.inf),
    ("gravity", -1.0), ("gravity", math.nan),
    ("friction", -0.1), ("friction", 1.5), ("friction", math.nan),
    ("spring_k", -1.0), ("spring_damping", -0.5), ("spring_rest_length", -1.0), ("spring_k", math.inf),
    ("grid_size", 0), ("grid_size", -3), ("grid_size", 2.5), ("grid_size", 10**6), ("grid_size", True),
    ("dt", 0.0), ("dt", -1e-3), ("dt", math.nan), ("dt", math.inf), ("dt", 1.0),
    ("integrator", "leapfrog"), ("integrator", ""),
    ("gravity_on", "yes"), ("boundary_on", 1), ("obstacles_on", None), ("show_partition", 0.0),
    ("lambda_", "0.1"),
]


@pytest.mark.parametrize("field,value", BAD)
def test_bad_value_names_field_and_range(field, value):
    with pytest.raises(ValueError) as exc:
        Params(**{field: value})
    msg = str(exc.value)
    assert msg.startswith(f"{field} = ")
    assert "must be" in msg
    if field not in ("gravity_on", "boundary_on", "obstacles_on", "show_partition", "integrator"):
        assert "[" in msg or "(" in msg  # the allowed range is spelled out


def test_replace_validates_and_rejects_unknown_fields():
    p = Params()
    assert p.replace(grid_size=30).grid_size == 30
    with pytest.raises(ValueError, match="dt"):
        p.replace(dt=-1.0)
    with pytest.raises(ValueError, match="unknown"):
        p.replace(speed=3)


def test_numbers_are_normalised():
    p = Params(grid_size=np.int64(4), dt=np.float32(1e-4), lambda_=1)
    assert type(p.grid_size) is int and type(p.dt) is float and type(p.lambda_) is float
    assert Params(grid_size=5.0).grid_size == 5


def test_integrators_listed():
    assert INTEGRATORS == ("euler", "symplectic_euler", "verlet", "rk4")
    for name in INTEGRATORS:
        assert Params(integrator=name).integrator == name
