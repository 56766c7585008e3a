"""The heat bath: stochastic velocity rescaling (Bussi, Donadio and Parrinello, J. Chem. Phys. 126, 014101, 2007).

Why this method: it samples the canonical ensemble exactly (unlike Berendsen's rescaling, which it reduces to
without its noise term), it acts on the kinetic energy alone (one number per application, so it costs one
reduction and one scaling pass, and it leaves the trajectory as smooth as plain dynamics between
applications), and with a time constant tau it relaxes the temperature as exp(-t / tau), as a person expects
from "heat it up". Langevin dynamics would also sample the ensemble but adds friction and noise to every
particle at every step.

Contract.
- The bath acts on the thermal (peculiar) velocities v - v_cm: the centre-of-mass motion (a block falling under
  gravity) is not heat and is kept. Degrees of freedom: N_f = 2 N - 2 (sim.instruments.kinetic_temperature
  counts the same).
- It is applied every `EVERY` steps, counted from the start of the run (so a run split into calls gives the
  same bits as one call), with the interval dt_b = EVERY dt: c = exp(-dt_b / tau), target kinetic energy
  K_t = N_f T / 2, and
      alpha^2 = c + (1 - c) K_t / (N_f K) (R1^2 + S) + 2 R1 sqrt(c (1 - c) K_t / (N_f K)),
  R1 a standard normal and S a chi-squared draw with N_f - 1 degrees of freedom (Bussi's eq. A7); the sign of
  alpha is that of R1 + sqrt(c N_f K / ((1 - c) K_t)).
- The draws come from `Thermostat`, a numpy Generator seeded by `Params.seed`, one (R1, S) pair per
  application, drawn in order, so the same seed gives the same run (and a rolled-back call replays the same
  draws).
- The heat it puts in, (alpha^2 - 1) K, is booked (as `loss_thermostat` = minus that) in the call's statistics,
  so `total + ledger` stays the conserved quantity with the bath on.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from .instruments import degrees_of_freedom
from .params import Params

EVERY = 10  # steps between applications: GROMACS' default (nsttcouple); tau is many such intervals


class Bath(NamedTuple):
    """The heat bath for one call (on = False: none)."""
    on: bool
    target: float        # T, energy units
    c: float             # exp(-EVERY dt / tau)
    phase: int           # steps done before this call, modulo EVERY
    draws: np.ndarray    # (applications in this call, 2): R1 and S for each, in order


@njit(cache=True, inline="always")
def bath_applies(bath, step):
    """Whether the bath acts after step `step` (0-based) of this call."""
    return bath.on and (bath.phase + step + 1) % EVERY == 0


@njit(cache=True, parallel=True)
def _velocity_sums(vel):
    sx = 0.0
    sy = 0.0
    s2 = 0.0
    for i in prange(vel.shape[0]):
        sx += vel[i, 0]
        sy += vel[i, 1]
        s2 += vel[i, 0] * vel[i, 0] + vel[i, 1] * vel[i, 1]
    return sx, sy, s2


@njit(cache=True, parallel=True)
def _rescale(vel, ux, uy, alpha):
    for i in prange(vel.shape[0]):
        vel[i, 0] = ux + alpha * (vel[i, 0] - ux)
        vel[i, 1] = uy + alpha * (vel[i, 1] - uy)


@njit(cache=True)
def csvr_alpha(kinetic, n_dof, target, c, r1, chi2):
    """The rescaling factor of Bussi's eq. A7 (see module) for thermal kinetic energy `kinetic`."""
    k_t = 0.5 * n_dof * target
    if kinetic <= 0.0 or c >= 1.0:
        return 1.0  # nothing to rescale (a frozen state stays frozen), or a bath too slow to act at all
    if k_t <= 0.0:
        return math.sqrt(c)  # a bath at T = 0: the kinetic energy decays as exp(-t / tau)
    f = k_t / (n_dof * kinetic)
    a2 = c + (1.0 - c) * f * (r1 * r1 + chi2) + 2.0 * r1 * math.sqrt(c * (1.0 - c) * f)
    sign = 1.0 if r1 + math.sqrt(c * n_dof * kinetic / ((1.0 - c) * k_t)) >= 0.0 else -1.0
    return sign * math.sqrt(max(a2, 0.0))


@njit(cache=True)
def apply_bath(vel, bath, application, stats):
    """Rescale the thermal velocities by the bath (draw row `application`); books the heat put in."""
    n = vel.shape[0]
    n_dof = degrees_of_freedom(n)
    if n_dof < 2:
        return
    sx, sy, s2 = _velocity_sums(vel)
    ux = sx / n
    uy = sy / n
    kinetic = 0.5 * (s2 - (sx * sx + sy * sy) / n)
    alpha = csvr_alpha(kinetic, n_dof, bath.target, bath.c, bath.draws[application, 0], bath.draws[application, 1])
    _rescale(vel, ux, uy, alpha)
    stats[0].loss_thermostat -= (alpha * alpha - 1.0) * kinetic


class Thermostat:
    """The bath's random numbers for a run (see module)."""

    def __init__(self, seed: int):
        self.rng = np.random.default_rng(seed)

    def bath(self, params: Params, n_particles: int, steps_done: int, nsteps: int) -> tuple[Bath, dict | None]:
        """The Bath for a call of `nsteps` steps after `steps_done`, and the generator state before its draws
        (to `rewind` to, should the call be rolled back; None when the bath is off: it draws nothing)."""
        phase = steps_done % EVERY
        on = params.thermostat_on and n_particles >= 2
        # Reading the generator's state builds a dict of Python ints: 10 us of a 1k particles' step call
        saved = self.rng.bit_generator.state if on else None
        count = (phase + nsteps) // EVERY if on else 0
        draws = np.empty((count, 2))
        df = degrees_of_freedom(n_particles) - 1  # S: the chi-squared of the N_f - 1 other degrees of freedom
        for k in range(count):  # one pair at a time, so any prefix of the draws is the same whatever the count
            draws[k, 0] = self.rng.standard_normal()
            draws[k, 1] = self.rng.chisquare(df)
        c = math.exp(-EVERY * params.dt / params.thermostat_tau)
        return Bath(on, params.thermostat_target, c, phase, draws), saved

    def rewind(self, saved: dict | None, params: Params, n_particles: int, steps_done: int, nsteps: int) -> Bath:
        """The generator back to `saved`, and the Bath of a shorter call (its draws are a prefix of the
        longer call's)."""
        if saved is not None:
            self.rng.bit_generator.state = saved
        return self.bath(params, n_particles, steps_done, nsteps)[0]
