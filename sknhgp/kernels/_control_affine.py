"""The control-affine kernel on X = [q, u], and the checks that it stays affine
in u: which columns a kernel reads, and which columns are inputs."""

from collections.abc import Sequence

import numpy as np
from sklearn.base import clone
from sklearn.gaussian_process.kernels import (
    ConstantKernel,
    DotProduct,
    Exponentiation,
    Kernel,
    KernelOperator,
    WhiteKernel,
)

from ._active_dims import ActiveDims


def control_affine_kernel(kernel: Kernel, input_dims: Sequence[int]) -> Kernel:
    r"""A kernel on X = [q, u] whose GP is control-affine: f(q, u) = g_0(q) + sum_j u_j g_j(q).

    .. math::
        k((q, u), (q', u')) = k_0(q, q') + \sum_j u_j u'_j \, k_j(q, q'),

    with k_0, k_1, ... independent copies of ``kernel`` (each with its own
    hyperparameters, learned by the marginal likelihood), so the drift g_0
    and every input vector field g_j are GPs of their own. Under a constraint
    that reads q only, the NH GP's field is admissible for every input u,
    and so is each g_j. Use it for a system driven by commands that enter
    linearly (a unicycle's speed and turn rate, a car's speed, torques at the
    acceleration level); a general kernel on [q, u] is for inputs that enter
    otherwise (a steering angle inside a sine).

    Parameters
    ----------
    kernel : Kernel
        The kernel of each g_j on the state columns of X: built of
        :class:`ActiveDims` terms (and constants), none of which reads an
        input column, so that the model is affine in u.
    input_dims : sequence of int
        The distinct columns of X holding the inputs u_1, u_2, ...

    Returns
    -------
    kernel : Kernel
        ``k_0 + sum_j ActiveDims(DotProduct(0), [u_j]) * k_j``, a scikit-learn
        kernel (its ``DotProduct`` terms are u_j u'_j, with no free parameter).

    Examples
    --------
    >>> import numpy as np
    >>> from sklearn.gaussian_process.kernels import RBF
    >>> from sknhgp.kernels import ActiveDims, control_affine_kernel
    >>> k = control_affine_kernel(ActiveDims(RBF(1.0), [0, 1, 2]), input_dims=[3, 4])
    >>> X = np.array([[0.0, 0.0, 0.1, 1.0, 0.2]])  # q = (x, y, phi), u = (v, w)
    >>> float(k(X)[0, 0])  # 1 + v^2 + w^2
    2.04
    """
    if not isinstance(kernel, Kernel):
        raise TypeError(
            "kernel must be a scikit-learn Kernel on the state columns, e.g. "
            f"ActiveDims(RBF(), [0, 1, 2]); got {type(kernel).__name__}"
        )
    if any(isinstance(k, WhiteKernel) for k in [kernel, *kernel.get_params().values()]):
        raise ValueError(
            f"kernel {kernel} holds a WhiteKernel: it would be copied into every input's "
            "term as a gain, and the noise is not one; add it to the result instead, "
            "control_affine_kernel(kernel, input_dims) + WhiteKernel()"
        )
    input_dims = _input_columns(input_dims)
    read = _columns_read(kernel)
    if read is None:
        raise ValueError(
            f"kernel {kernel} reads every column of X, the inputs {input_dims} too, so the "
            "model would not be affine in u: wrap it in ActiveDims(kernel, state columns)"
        )
    if read & set(input_dims):
        raise ValueError(
            f"kernel reads the input column(s) {sorted(read & set(input_dims))} of input_dims "
            f"(it reads {sorted(read)}): the model would not be affine in u; give kernel "
            "the state columns only"
        )
    total = clone(kernel)
    for dim in input_dims:
        gain = ActiveDims(DotProduct(sigma_0=0.0, sigma_0_bounds="fixed"), [dim])
        total = total + gain * clone(kernel)
    return total


def _input_columns(input_dims):
    """``input_dims`` as a list of distinct non-negative ints, or an error naming it."""
    if isinstance(input_dims, (int, np.integer)) and not isinstance(input_dims, bool):
        raise TypeError(f"input_dims must be a sequence of columns, e.g. [{input_dims}]")
    dims = list(input_dims) if isinstance(input_dims, Sequence | np.ndarray) else None
    if dims is None or any(
        isinstance(d, (bool, np.bool_)) or not isinstance(d, (int, np.integer)) for d in dims
    ):
        raise TypeError(
            f"input_dims must be a sequence of integer columns of X; got {input_dims!r}"
        )
    if not dims:
        raise ValueError("input_dims must name at least one column of X")
    if min(dims) < 0 or len(set(dims)) != len(dims):
        raise ValueError(
            f"input_dims must be distinct non-negative columns of X (one per input); got {dims}"
        )
    return [int(d) for d in dims]


def _columns_read(kernel):
    """The columns of X a kernel can depend on, or None for all of them.

    Sums, products and powers read the union of their parts; ActiveDims its
    columns; a constant or white kernel none. Any other kernel may read all.
    """
    if isinstance(kernel, ActiveDims):
        return set(kernel._checked_dims(np.iinfo(np.intp).max).tolist())
    if isinstance(kernel, (ConstantKernel, WhiteKernel)):
        return set()
    if isinstance(kernel, KernelOperator):
        parts = _columns_read(kernel.k1), _columns_read(kernel.k2)
        return None if None in parts else parts[0] | parts[1]
    if isinstance(kernel, Exponentiation):
        return _columns_read(kernel.kernel)
    return None
