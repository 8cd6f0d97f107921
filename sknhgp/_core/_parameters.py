"""Storing the parameters of ``__init__``: scikit-learn's one rule for them.

An estimator's (or a system's) ``__init__`` names its parameters in an explicit
signature, which ``get_params`` reads, and stores each of them as given under its
name, with no validation (that happens in ``fit``).
"""


def store_parameters(instance, arguments: dict) -> None:
    """Set every argument of ``__init__`` (its ``locals()``) on ``instance``, as given.

    It is the whole body of such an ``__init__``: the signature says what the
    parameters are, this keeps them.
    """
    for name, value in arguments.items():
        if name not in ("self", "__class__"):
            setattr(instance, name, value)
