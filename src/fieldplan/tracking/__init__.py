"""Closed-loop execution of plans on a (simulated) platform: paper III.B, eqs. (27)-(29).

Data flow: ``Plan -> Tracker (estimator, LQR, allocation) <-> Platform -> Run``.

- :class:`Platform` (protocol: ``measure()``, ``apply(commands)``) and
  :class:`SimulatedPlatform` (any field and built-in body, 2D or 3D, walls, contacts and
  static obstacles), with the model mismatch of :class:`Mismatch`.
- :class:`VelocityFilter`: eqs. (27)-(28). :func:`tracking_gain` / :func:`body_gain`: the LQR
  of eq. (29) for a point mass, a drag mass or an overdamped body.
- :class:`Allocator` (protocol) with :class:`DaqpAllocator` (default) and
  :class:`BvlsAllocator` (reference); :func:`allocate` classifies saturated steps;
  :func:`allocate_nonlinear` linearizes a field not linear in the command
  (:class:`ForceLinearization`) and solves the same QP.
- :class:`Tracker` and :func:`track` run one plan; :func:`track_many` runs ``K`` seeds over
  the machine's cores and summarizes them in an :class:`Ensemble`.
- :class:`Run` (immutable result, ``save`` / :func:`load_run`, ``fieldplan.run/1`` JSON).
- :mod:`fieldplan.tracking.problems`: synthetic, dynamically consistent plans for tests.

Settings and their defaults: :mod:`fieldplan.tracking.settings` (tests use the ideal plant,
the command line uses :data:`CLI_MISMATCH`, 0.2 mm camera noise and one sample of delay).
"""

from __future__ import annotations

from .allocation import (
    ALLOCATORS,
    Allocation,
    AllocationError,
    AllocationProblem,
    Allocator,
    BvlsAllocator,
    DaqpAllocator,
    ForceLinearization,
    allocate,
    allocate_nonlinear,
    make_allocator,
)
from .ensemble import track_many
from .estimator import VelocityFilter
from .lqr import body_gain, body_model, dlqr, double_integrator, tracking_gain
from .platform import Contact, ObstacleContact, Platform, ScaledField, SimulatedPlatform
from .run import FORMAT, Ensemble, Run, load_run, nrmse, position_errors
from .settings import (
    CLI_DELAY,
    CLI_MISMATCH,
    CLI_MISMATCH_DRAG,
    CLI_MISMATCH_GENERIC,
    CLI_NOISE,
    IDEAL,
    AllocationSettings,
    ControllerSettings,
    Mismatch,
    PlantSettings,
    TrackSettings,
)
from .tracker import Tracker, track

__all__ = [
    "ALLOCATORS",
    "CLI_DELAY",
    "CLI_MISMATCH",
    "CLI_MISMATCH_DRAG",
    "CLI_MISMATCH_GENERIC",
    "CLI_NOISE",
    "FORMAT",
    "IDEAL",
    "Allocation",
    "AllocationError",
    "AllocationProblem",
    "AllocationSettings",
    "Allocator",
    "BvlsAllocator",
    "Contact",
    "ControllerSettings",
    "DaqpAllocator",
    "ForceLinearization",
    "ObstacleContact",
    "ScaledField",
    "Ensemble",
    "Mismatch",
    "PlantSettings",
    "Platform",
    "Run",
    "SimulatedPlatform",
    "TrackSettings",
    "Tracker",
    "VelocityFilter",
    "allocate",
    "allocate_nonlinear",
    "body_gain",
    "body_model",
    "dlqr",
    "double_integrator",
    "load_run",
    "make_allocator",
    "nrmse",
    "position_errors",
    "track",
    "track_many",
    "tracking_gain",
]
