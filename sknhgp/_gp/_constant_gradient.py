r"""Learned constants of the constraint and the metric: the likelihood gradient.

The constants p (a wheel radius, an inertia ratio) enter the model only
through the projector P = P_M(q; p) and the particular solution f_p(q; p) of
A f = b. In ambient coordinates the observations are y ~ N(f_p + P mu, Sigma)
with Sigma = [P_i k_ij P_j^T] + diag(s_i^2 I), and with a = Sigma^-1 r,
r = y - f_p - P mu, the derivative of the log marginal likelihood is

    dL = sum_i a_i^T (dP_i (g_i + mu_i) + df_p,i) - sum_c u_c^T dP_i(c) h_c,

where g_i = sum_j k_ij C_j^T alpha_j is the posterior mean of the unprojected
latent at q_i and h_c = sum_j k_i(c),j C_j^T (G^-1)_jc, c running over the
reduced coordinates (u_c the column of U(q_i(c)) it belongs to). Everything
comes from the reduced factorisation: Sigma^-1 = U G^-1 U^T + s^-2 (I - U U^T).

For a constant rank of A(q), with dP_E = -(A^+ dA P_E) - (A^+ dA P_E)^T the
derivative of the Euclidean projector and P_Minv = P_M M^-1,

    dP_M = (I - P_M) dP_E P_M + P_Minv dP_E M (I - P_M) + P_Minv dM (I - P_M),
    df_p = -dP_M A^+ b + (I - P_M) (A^+ db - A^+ dA A^+ b + A^+ A^+T dA^T (I - A A^+) b).
"""

import copy
import types

import numpy as np
from sklearn.base import clone
from sklearn.utils import gen_batches

from .._geometry._frames import pseudo_inverse
from .._geometry._parametric import LiveConstraint, Parametric

# Working memory for the (N, n, block) pullback of G^-1 columns.
_BLOCK_BYTES = 64 * 2**20


def fitted_copy(func):
    """The fit's own copy of a callable parameter (constraint, metric, prior
    mean, basis): one whose constants the fit may change, and that the user's
    object no longer reaches.

    A :class:`LiveConstraint` (a discovery) is replaced by the constraint it has
    discovered: refitting the discovery must not change an estimator already
    fitted with it. Anything else but a plain function is deep-copied, as
    scikit-learn's ``clone`` copies such parameters: an object with
    ``get_params`` (``set_params(prior_mean__gain=...)`` reaches the estimator's
    parameter, never the fitted model, as ``kernel`` is copied into
    ``kernel_``), a callable instance, a partial, and a bound method with its
    object (``robot.constraint``: setting ``robot.radius`` afterwards must not
    change the fitted model). One that cannot be copied is kept as it is."""
    if isinstance(func, LiveConstraint):
        func = func.discovered()
    if isinstance(func, Parametric):
        return clone(func)
    if func is None or isinstance(func, (types.FunctionType, types.BuiltinFunctionType)):
        return func
    try:
        return copy.deepcopy(func)
    except Exception:  # e.g. an object holding a lock or a connection
        return func


def free_constants(constraint, metric):
    """The constants to learn: a list of (role, name, (low, high)), role 'constraint' or 'metric'."""
    return [
        (role, name, bounds)
        for role, func in (("constraint", constraint), ("metric", metric))
        if isinstance(func, Parametric)
        for name, bounds in func.free_parameters()
    ]


def _derivative(func, role, X, name):
    try:
        return func.derivative(np.array(X, copy=True), name)  # a copy: see _callables._call
    except Exception as exc:
        raise ValueError(
            f"{role}.derivative(X, {name!r}) raised {type(exc).__name__}: {exc}"
        ) from exc


def _checked(value, expected, what):
    value = np.asarray(value, dtype=np.float64)
    if value.shape != expected:
        raise ValueError(f"{what} must have shape {expected}; got {value.shape}")
    return value


def geometry_derivatives(constants, constraint, metric, X, A, b, M, frames):
    """(dP_i, df_p,i) for every learned constant: arrays (N, n, n) and (N, n)."""
    n_points, _, n = A.shape
    eye = np.eye(n)
    A_pinv = pseudo_inverse(A)
    P_E = eye - A_pinv @ A
    P = frames.projector()
    P_Minv = P if M is None else P @ np.linalg.inv(M)
    Q = eye - P
    derivatives = []
    for role, name, _ in constants:
        dA, db, dM = np.zeros_like(A), None, None
        if role == "constraint":
            value = _derivative(constraint, "constraint", X, name)
            dA, db = value if isinstance(value, tuple) else (value, None)
            dA = _checked(dA, A.shape, f"constraint.derivative(X, {name!r})")
            if db is not None:
                db = _checked(db, A.shape[:2], f"constraint.derivative(X, {name!r})[1]")
        else:
            dM = _checked(
                _derivative(metric, "metric", X, name),
                (n_points, n, n),
                f"metric.derivative(X, {name!r})",
            )
        half = A_pinv @ dA @ P_E
        dP_E = -half - half.transpose(0, 2, 1)
        if M is None:
            dP = dP_E
        else:
            dP = Q @ dP_E @ P + P_Minv @ dP_E @ M @ Q
            if dM is not None:
                dP += P_Minv @ dM @ Q
        df = np.zeros((n_points, n))
        if b is not None:
            x = np.einsum("ink,ik->in", A_pinv, b)  # A^+ b
            d_pinv_b = -np.einsum("ink,ikm,im->in", A_pinv, dA, x)
            range_residual = b - np.einsum("ikn,in->ik", A, x)  # (I - A A^+) b
            # A^+ A^+T dA^T (I - A A^+) b, zero for consistent b
            pulled = np.einsum("ink,in->ik", A_pinv, np.einsum("ikn,ik->in", dA, range_residual))
            d_pinv_b += np.einsum("ink,ik->in", A_pinv, pulled)
            if db is not None:
                d_pinv_b += np.einsum("ink,ik->in", A_pinv, db)
            df = -np.einsum("iab,ib->ia", dP, x) + np.einsum("iab,ib->ia", Q, d_pinv_b)
        derivatives.append((dP, df))
    return derivatives


def constant_gradient(frames, terms, alpha, G_inverse, residual, mean, noise, derivatives):
    """d log marginal likelihood / d constant for each (dP, df) in ``derivatives``.

    The ambient covariance of y is P_i [sum_r k_r(q_i, q_j) W_r] P_j^T plus the
    noise; a constant moves P (and the particular solution), so each term
    contributes through W_r times what k_r would with W = I.

    Parameters
    ----------
    frames : Frames
        Frames (and coupling) at the training points, without the output covariance.
    terms : list of (ndarray of shape (N, N), ndarray of shape (n, n) or None)
        Each term's signal kernel matrix K_r and its W_r (None: the identity).
    alpha : ndarray of shape (M,)
        G^-1 z.
    G_inverse : ndarray of shape (M, M)
        Inverse of the reduced Gram matrix plus noise.
    residual : ndarray of shape (N, n)
        r = y - f_p - P mu, ambient.
    mean : ndarray of shape (N, n)
        mu, the unprojected prior mean.
    noise : ndarray of shape (N,)
        s_i^2.
    derivatives : list of (dP, df)
        From :func:`geometry_derivatives`, in the units of ``residual``.
    """
    lifted = frames.lift(alpha)
    off = residual - frames.lift(frames.reduce(residual))  # (I - U U^T) r
    # s_i = 0 only where D_q = R^n, and there the off-distribution part is zero
    a = lifted + np.divide(off, noise[:, None], out=np.zeros_like(off), where=noise[:, None] > 0)
    pulled_alpha = frames.pullback(alpha)
    g = mean + sum(_outputs(W, K @ pulled_alpha) for K, W in terms)
    # h_c = sum_r W_r sum_j k_r(q_i(c), q_j) C_j^T (G^-1)_jc, in blocks of columns c
    h = np.zeros((frames.n_outputs, frames.n_reduced))
    width = max(1, _BLOCK_BYTES // (8 * frames.n_points * frames.n_outputs))
    for cols in gen_batches(frames.n_reduced, width):
        pulled = frames.pullback(G_inverse[:, cols])  # (N, n, c)
        for K, W in terms:
            spread = np.einsum("cj,jac->ac", K[frames.owner[cols]], pulled)
            h[:, cols] += spread if W is None else W @ spread
    u = frames.columns  # (M, n): u_c
    gradient = []
    for dP, df in derivatives:
        data = np.einsum("ia,iab,ib->", a, dP, g) + np.sum(a * df)
        spread = np.einsum("ca,cab,bc->", u, dP[frames.owner], h)
        gradient.append(data - spread)
    return np.array(gradient)


def _outputs(W, V):
    """V (N, n) with W applied to every row (W symmetric; None: the identity)."""
    return V if W is None else V @ W
