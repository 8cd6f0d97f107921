"""Ways to give the constraint distribution D_q to an estimator.

``NonholonomicGPRegressor(constraint=...)`` takes a callable returning the
constraint matrices A(q). Often a user has a basis B(q) of D_q instead (the
columns of the admissible velocities): :class:`FromBasis` turns it into a
constraint whose kernel is exactly the span of B(q).

A constraint (or a ``metric``) whose constants are not known exactly, a wheel
radius or an inertia, subclasses :class:`Parametric`: the estimator then learns
those constants by the marginal likelihood with the kernel hyperparameters,
and GridSearchCV can tune them as nested parameters (``constraint__radius``).
:class:`DiagonalMetric` is a constant metric: which outputs the constraint
corrects.
"""

# FromBasis in _from_basis, AccelerationConstraint in _acceleration; the
# discovery: its library (_library), support search (_search), choice of the
# rows and k (_selection), checks off the data (_evidence), equations
# (_formatting), results (_discovered) and estimator (_discovery)
from .._geometry._parametric import Parametric
from ._acceleration import AccelerationConstraint
from ._discovered import DiscoveredBasis, DiscoveredConstraint
from ._discovery import ConstraintDiscovery
from ._from_basis import FromBasis
from ._library import TrigonometricLibrary
from ._metric import DiagonalMetric

__all__ = [
    "AccelerationConstraint",
    "ConstraintDiscovery",
    "DiscoveredBasis",
    "DiagonalMetric",
    "DiscoveredConstraint",
    "FromBasis",
    "Parametric",
    "TrigonometricLibrary",
]
