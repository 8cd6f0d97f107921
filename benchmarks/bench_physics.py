"""How far the MuJoCo systems are from their kinematic formula: slip and velocity error.

For each physics system, along its test trajectory: the slip max |A(q) q'| and
its mean, the mean error |q' - f_nom| of the kinematic model the user has
(``nominal_field``), and the mean planar error of that model's rollout. For
the disk also the error of the field its servos are asked for
(``commanded_field``): what lag and slip alone cost.

Run ``python benchmarks/bench_physics.py`` (needs ``pip install sknhgp[physics]``).
"""

import argparse

import numpy as np

from sknhgp import rollout
from sknhgp.systems import PhysicsDifferentialDrive, PhysicsRollingDisk

# no options: --help says what the script measures (and any other argument is refused)
argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args()


def planar(states, q):
    return np.linalg.norm(states[:, :2] - q[:, :2], axis=1).mean()


def report(name, system, X, q, t, fields, control=None):
    velocity = system.test_velocities()
    slip = system.slip(q, velocity)
    print(
        f"{name}: slip max {slip.max():.4f}, mean {slip.mean():.4f} (speed {np.linalg.norm(velocity[:, :2], axis=1).mean():.2f})"
    )
    for label, field in fields.items():
        error = np.linalg.norm(velocity - field(X), axis=1).mean()
        rolled = rollout(field, q[0], t, control=control, rtol=1e-6, atol=1e-8)
        print(f"  {label:28s} velocity error {error:.4f}, rollout error {planar(rolled, q):.4f}")


disk = PhysicsRollingDisk()
t, q = disk.test_trajectory()
report(
    "PhysicsRollingDisk (25 s)",
    disk,
    q,
    q,
    t,
    {
        "kinematic nominal model": disk.nominal_field,
        "commanded (servo target)": disk.commanded_field,
    },
)
robot = PhysicsDifferentialDrive()
t, u, q = robot.test_trajectory()
report(
    "PhysicsDifferentialDrive (10 s)",
    robot,
    np.hstack([q, u]),
    q,
    t,
    {"kinematic model (exact r, b)": robot.nominal_field},
    control=u,
)
