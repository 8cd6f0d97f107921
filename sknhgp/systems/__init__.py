r"""Nonholonomic systems with known constraints, true and nominal fields, and data.

The first-order (kinematic) systems are q' = f(q), with f(q) = B(q) \nu(q)
in the distribution D_q = ker A(q): :class:`NonholonomicSystem` and the
paper's :class:`VerticalRollingDisk` (``_first_order``), the planar examples
(``_planar``). The commanded ones, q' = f(q, u), are
:class:`CommandedSystem`'s (``_commanded``). The second-order systems
(:class:`SecondOrderSystem` and its subclasses, ``_second_order*``, with
their learnable constraints and mass matrices in ``_learnable``) are
mechanical instead: the state is X = (q, q'), the output the acceleration
q'', and ``constraint(X)`` returns the pair (A, b) of the differentiated
constraints A(q) q'' = b(q, q'), with ``mass_matrix(X)`` for Gauss'
principle. The physics systems (``_physics``) are simulated by MuJoCo.

Each system offers ``coordinates`` (names), ``angles`` (columns that are
angles), ``constraint(X)`` (A, batched), ``basis(X)`` (B, batched), its
fields, ``training_data`` and ``test_trajectory``, which returns a
:class:`Trajectory` (``_base``, the shared base). Its bound methods pickle
with it, so ``constraint=system.constraint`` survives ``clone``, ``pickle``
and ``joblib``.
"""

# The helpers and imports this namespace held before it was split into
# modules (#26), so that importing them from here still works.
import pickle  # noqa: F401

import numpy as np  # noqa: F401
from sklearn.utils import check_random_state  # noqa: F401

from .._core._typing import Array, ArrayLike, RandomState  # noqa: F401
from .._rollout import rollout, time_grid  # noqa: F401
from ._base import Trajectory, smooth_commands  # noqa: F401 (smooth_commands)
from ._commanded import CommandedCar, CommandedSystem, CommandedUnicycle
from ._first_order import NonholonomicSystem, VerticalRollingDisk
from ._learnable import (
    RollingDiskConstraint,
    RollingDiskMassMatrix,
    UnicycleConstraint,
    UnicycleMassMatrix,
)
from ._physics import PhysicsRollingDisk  # simulated by MuJoCo
from ._physics_drive import PhysicsDifferentialDrive
from ._planar import (
    ChaplyginSleigh,
    KinematicCar,
    NonholonomicIntegrator,
    OmnidirectionalRobot,
    Unicycle,
)
from ._second_order import SecondOrderSystem
from ._second_order_disk import SecondOrderRollingDisk, TorqueDrivenRollingDisk
from ._second_order_unicycle import SecondOrderUnicycle
from ._settings import (  # noqa: F401
    check_protocol,
    draw_rows,
    missing,
    non_negative,
    positive,
    vector,
)

__all__ = [
    "NonholonomicSystem",
    "VerticalRollingDisk",
    "Unicycle",
    "ChaplyginSleigh",
    "KinematicCar",
    "NonholonomicIntegrator",
    "OmnidirectionalRobot",
    "CommandedSystem",
    "CommandedUnicycle",
    "CommandedCar",
    "SecondOrderSystem",
    "SecondOrderRollingDisk",
    "TorqueDrivenRollingDisk",
    "SecondOrderUnicycle",
    "RollingDiskConstraint",
    "RollingDiskMassMatrix",
    "UnicycleConstraint",
    "UnicycleMassMatrix",
    "PhysicsRollingDisk",
    "PhysicsDifferentialDrive",
    "Trajectory",
]
