r"""The output covariance of the latent field: g ~ GP(0, sum_r k_r(q, q') W_r).

The multi-output nonholonomic kernel is

    K_NH(q, q') = P(q) [ sum_r k_r(q, q') W_r ] P(q'),   W_r = L_r L_r^T,

the paper's P(q) k(q, q') P(q') being one term with W = I. Writing
g = sum_r L_r g_r with independent g_r ~ GP(0, k_r I), the term r enters the
reduced coordinates h = C(q) g through the coupling C(q) L_r in place of C(q)
(see :meth:`~sknhgp._geometry._frames.Frames.mixed`), so its Gram blocks are
k_r(q_i, q_j) (C_i L_r)(C_j L_r)^T and nothing ambient is ever formed. With
one term this is the intrinsic coregionalisation model (ICM), with several the
linear model of coregionalisation (LMC) of GPflow and GPyTorch, here inside
the projection.

An :class:`OutputCovariance` is one W and its packing (the parameters the
optimiser moves); an :class:`OutputPrior` is the list of terms (k_r, W_r).
"""

import itertools
from numbers import Integral

import numpy as np
from sklearn.base import clone
from sklearn.gaussian_process.kernels import Kernel

from .._core._callables import real_array
from ._noise import _contains_white, signal_part

STRUCTURES = ("shared", "diagonal", "full")
# One term per output, each with a scalar kernel of its own: W_a = w_a e_a e_a^T.
INDEPENDENT = "independent"
POOLED = "pooled"

# Bounds of the learned entries: log w of a diagonal W and log L_jj of a
# Cholesky factor (W's diagonal then spans the same 1e-5 .. 1e5), and the
# off-diagonal entries of L.
_LOG_VARIANCE_BOUNDS = (np.log(1e-5), np.log(1e5))
_LOG_FACTOR_BOUNDS = (0.5 * np.log(1e-5), 0.5 * np.log(1e5))
_OFF_DIAGONAL_BOUNDS = (-1e2, 1e2)
# Relative eigenvalue below which a fixed W counts as not positive semidefinite.
_PSD_TOLERANCE = 1e-10

# The r-th extra LMC term starts with its length scales times this to the r:
# identical copies of one kernel would get identical gradients and stay equal.
_LENGTH_SCALE_SPREAD = 3.0


class _Axis(int):
    """The structure of the a-th term of ``"independent"``: W = w e_a e_a^T, log w learned."""


class OutputCovariance:
    """One output covariance W = L L^T of n outputs, and its packing.

    Parameters
    ----------
    structure : {"shared", "diagonal", "full"}, int or ndarray of shape (n, n)
        ``"shared"``: W = I, nothing learned (the paper's kernel).
        ``"diagonal"``: W = diag(w), the log w learned (a scale per output).
        ``"full"``: W = L L^T with L lower triangular, learned (log of its
        diagonal, its entries below), any positive definite W.
        An int r: W = L L^T with L of shape (n, r), lower trapezoidal, rank r.
        An array: that W, fixed (symmetric positive semidefinite).
        An ``_Axis(a)``: W = w e_a e_a^T, log w learned (a term of ``"independent"``).
    n : int
        The number of outputs.
    name : str, default="output_covariance"
        What the errors call it (``output_covariance[r]`` for a list's term).
    """

    def __init__(self, structure, n, name="output_covariance"):
        self.structure, self.n = structure, n
        self.fixed = None
        if isinstance(structure, _Axis):
            self.kind, self.axis = "axis", int(structure)
            rank = 1
        elif isinstance(structure, np.ndarray):
            self.kind = "fixed"
            self.fixed = _factor_of_fixed(structure, n, name)
            rank = self.fixed.shape[1]
        elif isinstance(structure, str) and structure in STRUCTURES:
            self.kind = "triangular" if structure == "full" else structure
            rank = n
        elif _is_rank(structure):
            self.kind = "triangular"
            if not 1 <= structure <= n:
                raise ValueError(
                    f"{name}={structure}: a rank must be between 1 and the number of outputs, {n}."
                )
            rank = int(structure)
        else:
            raise _unknown(structure, name)
        self.rank = rank
        rows, cols = np.tril_indices(n, m=rank) if self._triangular else (None, None)
        self._rows, self._cols = rows, cols

    @property
    def _triangular(self):
        return self.kind == "triangular"

    @property
    def identity(self):
        """W = I: the term is the paper's kernel, with its Kronecker shortcuts."""
        return self.kind == "shared"

    @property
    def n_params(self):
        if self.kind in ("fixed", "shared"):
            return 0
        if self.kind == "diagonal":
            return self.n
        if self.kind == "axis":
            return 1
        return self._rows.size

    def initial(self):
        """The packed parameters of the start: W = I, or for a rank r < n the L whose
        first r rows are I_r and whose others are 1/sqrt(r) (unit variances)."""
        start = np.zeros(self.n_params)  # log 1 on the diagonal, 0 below
        if self._triangular and self.rank < self.n:
            start[self._rows >= self.rank] = 1.0 / np.sqrt(self.rank)
        return start

    def faint(self, scale):
        """The packed parameters of ``scale`` times the start's W (see :meth:`initial`),
        a term nearly switched off; None where W is not learned (fixed, or I)."""
        if self.n_params == 0:
            return None
        if not self._triangular:  # log w
            return self.initial() + np.log(scale)
        diagonal = self._diagonal_mask()  # log L[i, i]; the entries below L[i, j]
        start = self.initial()
        return np.where(diagonal, start + 0.5 * np.log(scale), start * np.sqrt(scale))

    def bounds(self):
        if self.kind in ("diagonal", "axis"):
            return np.tile(_LOG_VARIANCE_BOUNDS, (self.n_params, 1))
        if not self._triangular:
            return np.zeros((0, 2))
        on_diagonal = (self._rows == self._cols)[:, None]
        return np.where(on_diagonal, _LOG_FACTOR_BOUNDS, _OFF_DIAGONAL_BOUNDS)

    def restart(self, rng):
        """A random start: log-uniform scales, no correlation."""
        start = self.initial()
        if self.n_params:
            low, high = self.bounds().T
            diagonal = self._diagonal_mask()
            start[diagonal] = rng.uniform(low[diagonal], high[diagonal])
        return start

    def parameter_names(self):
        """What each packed parameter is, for messages: log W[a, a], log L[i, i] or L[i, j]."""
        if self.kind == "diagonal":
            return [f"log W[{a}, {a}]" for a in range(self.n)]
        if self.kind == "axis":
            return [f"log W[{self.axis}, {self.axis}]"]
        if not self._triangular:
            return []
        return [
            f"log L[{i}, {j}]" if i == j else f"L[{i}, {j}]" for i, j in zip(self._rows, self._cols)
        ]

    def _diagonal_mask(self):
        if self.kind in ("diagonal", "axis"):
            return np.ones(self.n_params, dtype=bool)
        return self._rows == self._cols

    def factor(self, params):
        """L of shape (n, rank), or None for W = I (the caller's shortcut)."""
        if self.identity:
            return None
        if self.kind == "fixed":
            return self.fixed
        if self.kind == "diagonal":
            return np.diag(np.exp(0.5 * params))
        if self.kind == "axis":
            L = np.zeros((self.n, 1))
            L[self.axis, 0] = np.exp(0.5 * params[0])
            return L
        L = np.zeros((self.n, self.rank))
        diagonal = self._diagonal_mask()
        L[self._rows, self._cols] = np.where(diagonal, np.exp(params), params)
        return L

    def gradient(self, params, dL):
        """d objective / d params from d objective / d L (n, rank)."""
        if self.kind == "diagonal":
            return 0.5 * np.diag(dL) * np.exp(0.5 * params)
        if self.kind == "axis":
            return 0.5 * dL[self.axis] * np.exp(0.5 * params)
        if not self._triangular:
            return np.zeros(0)
        entries = dL[self._rows, self._cols]
        return np.where(self._diagonal_mask(), entries * np.exp(params), entries)


def _is_rank(structure):
    return isinstance(structure, Integral) and not isinstance(structure, bool)


def _unknown(structure, name="output_covariance"):
    return ValueError(
        f"{name} must be 'shared', 'diagonal', 'full', 'independent', 'pooled', "
        f"a rank (int), an (n, n) array or a list of these; got {structure!r}."
    )


def _factor_of_fixed(W, n, name="output_covariance"):
    """L with L L^T = W for a fixed symmetric positive semidefinite W, or a clear
    error that calls it ``name``."""
    W = real_array(W, f"{name}: a fixed W must be", ValueError)
    if W.shape != (n, n):
        raise ValueError(
            f"{name}: a fixed W must have shape (n_outputs, n_outputs) = ({n}, {n}); got {W.shape}."
        )
    if not np.all(np.isfinite(W)):
        raise ValueError(f"{name}: the fixed W has NaN or infinite entries.")
    if not np.allclose(W, W.T, rtol=1e-12, atol=1e-12 * np.max(np.abs(W), initial=0.0)):
        raise ValueError(f"{name}: the fixed W is not symmetric.")
    values, vectors = np.linalg.eigh(0.5 * (W + W.T))
    peak = np.max(np.abs(values), initial=0.0)
    if peak == 0 or values.min() < -_PSD_TOLERANCE * peak:
        raise ValueError(
            f"{name}: the fixed W is not positive semidefinite (eigenvalues "
            f"{np.array2string(values, precision=3)}); give a covariance matrix, or a "
            "structure to learn ('diagonal', 'full', a rank)."
        )
    kept = values > _PSD_TOLERANCE * peak
    return vectors[:, kept] * np.sqrt(values[kept])


def _spread(kernel, factor):
    """A copy of ``kernel`` with every free length scale multiplied by ``factor``."""
    kernel = clone(kernel)
    params = kernel.get_params()
    updates = {}
    for h in kernel.hyperparameters:
        if h.name.endswith("length_scale") and not h.fixed:
            low, high = np.log(np.asarray(h.bounds, dtype=float).T)
            value = np.log(np.asarray(params[h.name], dtype=float) * factor)
            # bounds are (n_elements, 2): keep a scalar length scale a scalar
            updates[h.name] = np.exp(np.clip(value, low, high)).reshape(np.shape(value))
    kernel.set_params(**{k: (float(v) if v.ndim == 0 else v) for k, v in updates.items()})
    return kernel


def _independent_entries(kernel, n):
    """``"independent"``: the a-th term is (w_a e_a e_a^T, a copy of ``kernel``), so
    that g's outputs are independent GPs, each with its own hyperparameters; the
    first copy keeps the WhiteKernel (one noise for all outputs)."""
    return [(_Axis(a), clone(kernel if a == 0 else signal_part(kernel))) for a in range(n)]


def _pooled_entries(kernel, n):
    """``"pooled"``: a term of ``kernel`` with a learned diagonal W that the outputs
    share, and ``"independent"``'s n terms (copies of its signal part) beside it."""
    own = [(_Axis(a), clone(signal_part(kernel))) for a in range(n or 0)]
    return [("diagonal", clone(kernel)), *own]


def is_independent(spec):
    return isinstance(spec, str) and spec == INDEPENDENT


def is_pooled(spec):
    return isinstance(spec, str) and spec == POOLED


def is_uncorrelated(spec):
    """``output_covariance=spec`` keeps g's outputs uncorrelated whatever is learned
    (W = I, diagonal or fixed diagonal W's, or a list of these): by the structure,
    so that the layouts without a constraint do not change with the optimiser's end."""
    if is_independent(spec) or is_pooled(spec):
        return True
    for entry in spec if isinstance(spec, list) else [spec]:
        structure = entry[0] if isinstance(entry, tuple) and len(entry) == 2 else entry
        if isinstance(structure, np.ndarray):
            square = structure.ndim == 2 and structure.shape[0] == structure.shape[1]
            if not square or np.any(structure[~np.eye(len(structure), dtype=bool)]):
                return False
        elif not (isinstance(structure, str) and structure in ("shared", "diagonal")):
            return False  # "full", a rank
    return True


def _entries(spec, kernel, n):
    """(structure, kernel) of every term of ``output_covariance=spec``.

    A list gives one term each: an entry is a structure, or a pair
    (structure, kernel) with a scalar kernel of its own. Terms without one get
    a copy of ``kernel``'s signal part, the r-th with its length scales
    multiplied by 3**r. The observation noise (a WhiteKernel) belongs to the
    first term's kernel only.
    """
    if is_independent(spec) or is_pooled(spec):
        return (_independent_entries if is_independent(spec) else _pooled_entries)(kernel, n)
    entries = list(spec) if isinstance(spec, list) else [spec]
    if not entries:
        raise ValueError("output_covariance: an empty list has no term; give at least one.")
    terms = []
    for r, entry in enumerate(entries):
        structure, own = entry if isinstance(entry, tuple) and len(entry) == 2 else (entry, None)
        if is_independent(structure) or is_pooled(structure):
            raise ValueError(
                f"output_covariance[{r}]: {structure!r} is a sum of terms by itself; "
                "give it alone, not in a list."
            )
        if own is not None and not isinstance(own, Kernel):
            raise TypeError(
                f"output_covariance[{r}]: a pair must be (structure, kernel) with a "
                f"scikit-learn Kernel; got {type(own).__name__}."
            )
        if own is None:
            own = kernel if r == 0 else _spread(signal_part(kernel), _LENGTH_SCALE_SPREAD**r)
        if r > 0 and _contains_white(own):
            raise ValueError(
                f"output_covariance[{r}]: the kernel of an extra term has a WhiteKernel; "
                "the observation noise belongs to the first term's kernel only."
            )
        terms.append((structure, clone(own)))
    return terms


def check_one_first_kernel(spec, kernel):
    """A ValueError if both ``kernel`` (the estimator's, None if not given) and the
    first term of ``spec`` give the first term's kernel: one of them would be
    ignored (with its WhiteKernel, the noise)."""
    first = spec[0] if isinstance(spec, list) and spec else None
    if (
        kernel is not None
        and isinstance(first, tuple)
        and len(first) == 2
        and isinstance(first[1], Kernel)
    ):
        raise ValueError(
            "output_covariance[0] has a kernel of its own and kernel is given too: the "
            "first term's kernel is the estimator's kernel (with the WhiteKernel of the "
            "noise). Give it once: as kernel, with output_covariance[0] a structure alone."
        )


def prior_terms(spec, kernel):
    """The (k_r, L_r) of the unfitted prior: a fixed W as given, W = I where learned
    (``"independent"``'s identical copies of ``kernel`` sum to k I: the shared prior)."""
    if is_independent(spec):
        return [(clone(kernel), None)]
    if is_pooled(spec):  # W = I, and the copies' k I
        return [(clone(kernel), None), (clone(signal_part(kernel)), None)]
    terms = []
    for (structure, own), name in zip(_entries(spec, kernel, None), _term_names(spec)):
        if isinstance(structure, np.ndarray):  # checked as in a fit (its n: its own rows)
            n = len(structure) if structure.ndim else 0
            terms.append((own, _factor_of_fixed(structure, n, name)))
        elif (isinstance(structure, str) and structure in STRUCTURES) or (
            _is_rank(structure) and structure >= 1
        ):
            terms.append((own, None))
        else:
            raise _unknown(structure, name)
    return terms


def _term_names(spec):
    """What the errors call each term: output_covariance[r] in a list."""
    if isinstance(spec, list):
        return [f"output_covariance[{r}]" for r in range(len(spec))]
    return itertools.repeat("output_covariance")


class OutputPrior:
    """The prior covariance sum_r k_r(q, q') W_r of the latent g, and its packing.

    Parameters
    ----------
    kernels : list of Kernel
        The scalar kernels k_r; the first carries the observation noise.
    covariances : list of OutputCovariance
    values : list of ndarray
        The packed parameters of each W_r.
    """

    def __init__(self, kernels, covariances, values):
        self.kernels, self.covariances, self.values = kernels, covariances, values

    @classmethod
    def initial(cls, spec, kernel, n):
        """The prior of ``output_covariance=spec`` before fitting (W = I where learned)."""
        entries = _entries(spec, kernel, n)
        covariances = [
            OutputCovariance(structure, n, name)
            for (structure, _), name in zip(entries, _term_names(spec))
        ]
        return cls([k for _, k in entries], covariances, [c.initial() for c in covariances])

    @property
    def kernel(self):
        """The first term's kernel: it carries the observation noise."""
        return self.kernels[0]

    @property
    def shared(self):
        """One term with W = I: the paper's kernel P k P."""
        return len(self.kernels) == 1 and self.covariances[0].identity

    def factors(self):
        """L_r of every term (None for W = I)."""
        return [c.factor(v) for c, v in zip(self.covariances, self.values)]

    def terms(self):
        """(k_r, L_r) of every term."""
        return list(zip(self.kernels, self.factors()))

    def matrices(self):
        """W_r = L_r L_r^T of every term, shape (n, n)."""
        return [
            np.eye(c.n) if L is None else L @ L.T for c, L in zip(self.covariances, self.factors())
        ]

    # ------------------------------------------------------------ the packing
    @property
    def n_theta(self):
        """Entries of the kernels' theta, all terms."""
        return sum(k.theta.size for k in self.kernels)

    @property
    def n_params(self):
        """Kernel thetas, then the parameters of every W."""
        return self.n_theta + sum(c.n_params for c in self.covariances)

    def vector(self):
        return np.concatenate([k.theta for k in self.kernels] + list(self.values))

    def bounds(self):
        parts = [np.reshape(k.bounds, (-1, 2)) for k in self.kernels]
        return np.vstack(parts + [c.bounds() for c in self.covariances])

    def restart(self, rng):
        """Log-uniform kernel hyperparameters and output scales inside the bounds."""
        bounds = self.bounds()[: self.n_theta]
        if not np.isfinite(bounds).all():
            raise ValueError(
                "Multiple optimizer restarts (n_restarts_optimizer>0) requires that all "
                "bounds are finite."
            )
        kernels = rng.uniform(bounds[:, 0], bounds[:, 1]) if bounds.size else np.zeros(0)
        return np.concatenate([kernels] + [c.restart(rng) for c in self.covariances])

    def unpack(self, vector):
        """The prior at ``vector`` (fresh kernels; the given ones are not changed)."""
        kernels, start = [], 0
        for kernel in self.kernels:
            stop = start + kernel.theta.size
            kernel = clone(kernel)
            if not np.array_equal(kernel.theta, vector[start:stop]):  # exp(log(v)) may not be v
                kernel.theta = vector[start:stop]
            kernels.append(kernel)
            start = stop
        values = []
        for covariance in self.covariances:
            stop = start + covariance.n_params
            values.append(np.array(vector[start:stop], dtype=np.float64))
            start = stop
        return OutputPrior(kernels, self.covariances, values)

    def gradient(self, kernel_terms, factor_terms):
        """The packed gradient from each kernel's theta gradient and each d / dL_r."""
        parts = list(kernel_terms)
        for covariance, value, dL in zip(self.covariances, self.values, factor_terms):
            parts.append(covariance.gradient(value, dL) if covariance.n_params else np.zeros(0))
        return np.concatenate(parts)
