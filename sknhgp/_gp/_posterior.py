"""Posteriors of the latent field, built by exact or sparse inference (or none: the prior).

The model is f = f_p + P (mu + offset) + scale * P g with g ~ GP(0, k I_n):
f_p the particular solution of affine constraints, mu the prior mean, offset and
scale the target normalisation, P = U C the projector onto D_q (P_M with a
metric). A :class:`LatentPosterior` is the (Gaussian) posterior of g in
normalised units; a :class:`FieldPosterior` adds the frames, the prior mean and
the units, and answers the mean, variance, covariance and samples of f at query
points. The prior is the exact posterior of no data: prediction never asks
whether the estimator was fitted (as GPflow's posteriors, GPyTorch's prediction
strategies).

At query points with frames U'(x) and coupling C'(x) the reduced coordinates
h = C'(x) g(x) have Cov(h) = gram(K'') - V^T V, V = L^-1 Cov(z, h) what the
data explain; f = U' h, so every mean, sample and covariance is admissible.
"""

from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_triangular

from .._core._callables import _call, evaluate_prior_mean
from .._core._warn import warn
from .._geometry._frames import Frames, concatenate_frames, frames_at
from .._linalg._gram import KroneckerGram
from .._linalg._noise import signal_diag, signal_kernel


def _cross(kernel, X, Y):
    """k(X, Y), (len(X), len(Y)), without calling the kernel on no points."""
    if len(X) == 0 or len(Y) == 0:
        return np.zeros((len(X), len(Y)))
    return kernel(X, Y)


def _prior_kernel(kernel, X, Y):
    """The signal part of k(X, Y): k(X) without its WhiteKernel part when Y is X."""
    return signal_kernel(kernel, X)[0] if Y is X and len(X) else _cross(kernel, X, Y)


def _root(cov):
    """A square root R R^T = cov of a PSD matrix (negative rounding clipped)."""
    eigenvalues, eigenvectors = np.linalg.eigh(cov)
    return eigenvectors * np.sqrt(np.maximum(eigenvalues, 0))


class ReducedCovariance:
    """Cov(f) = U' Cov(h) U'^T for a dense covariance of the query's reduced coordinates."""

    def __init__(self, cov, frames):
        self.cov, self.frames = cov, frames

    def dense(self):
        """Sample-major (N' n, N' n) ambient covariance."""
        size = self.frames.n_points * self.frames.n_outputs
        rows = self.frames.lift(self.cov).reshape(size, self.frames.n_reduced)
        return self.frames.lift(rows.T).reshape(size, size)

    def sample(self, rng, n_samples):
        """Draws of shape (N', n, n_samples)."""
        noise = rng.standard_normal((self.cov.shape[0], n_samples))
        return self.frames.lift(_root(self.cov) @ noise)


class KroneckerCovariance:
    """Cov(f) = sum_j C_j (x) w_j w_j^T: one scalar N' x N' covariance per direction w_j.

    The form of the posterior when training and query points each share one
    frame (see :meth:`KroneckerGram.scalar_cross`).
    """

    def __init__(self, scalars, directions, n_points):
        self.scalars, self.directions = scalars, directions  # list of (N', N'), (m', n)
        self.n_points = n_points  # N', also when m' = 0 (D_q = {0}: no scalars)

    def dense(self):
        return sum(np.kron(c, np.outer(w, w)) for c, w in zip(self.scalars, self.directions))

    def per_output(self):
        """The (N', N', n) covariance of each output with itself: sum_j C_j w_j[a]^2."""
        n_points = self.n_points
        blocks = np.zeros((n_points, n_points, self.directions.shape[1]))
        for c, w in zip(self.scalars, self.directions):
            blocks += c[:, :, None] * w**2
        return blocks

    def sample(self, rng, n_samples):
        n_points = self.n_points
        noise = rng.standard_normal((n_points, len(self.scalars) * n_samples))
        draws = np.zeros((n_points, self.directions.shape[1], n_samples))
        root = None
        for j, (c, w) in enumerate(zip(self.scalars, self.directions)):
            if root is None or c is not self.scalars[j - 1]:
                root = _root(c)
            draws += (root @ noise[:, j * n_samples : (j + 1) * n_samples])[:, None, :] * w[:, None]
        return draws


@dataclass
class PathTerms:
    """What a sample path keeps of the points it has revealed (see :mod:`._sample_paths`).

    The reduced coordinates h of those points have the covariance
    ``posterior.path_cross(a, b)`` with those of another set, computed from
    the ``factors`` that whiten what the data explain; the field there is
    ``mean + lift @ h``.
    """

    X: np.ndarray
    frames: object  # Frames of the points (None for the adapted GPs)
    factors: tuple  # (the sparse terms' stacked R_r or None, reduced factor): see path_factors
    mean: np.ndarray  # (N', n), the units of y
    lift: np.ndarray  # (N' n, M'): f - mean = lift @ h, the units of y

    def concat(self, other):
        """The terms of both sets of points, ``self``'s first."""
        join = [
            None if a is None else np.concatenate([a, b], axis=1)
            for a, b in zip(self.factors, other.factors)
        ]
        return PathTerms(
            np.concatenate([self.X, other.X]),
            None if self.frames is None else concatenate_frames(self.frames, other.frames),
            tuple(join),
            None,  # only the newest points are lifted
            None,
        )


class LatentPosterior:
    """Posterior of the unprojected latent g: mean sum_r k_r(x, support) weights_r,
    and the covariance corrections that the subclasses know how to whiten.

    ``terms`` are the prior's (k_r, L_r), g ~ GP(0, sum_r k_r L_r L_r^T) (L_r
    None for W = I, see :mod:`._output`); ``weights`` one array per term.
    """

    def __init__(self, terms, support, weights):
        self.terms, self.support, self.weights = terms, support, weights
        self.kernel = terms[0][0]  # the first term's: it carries the noise

    @property
    def shared(self):
        """One term with W = I: the paper's kernel and its Kronecker shortcuts."""
        return len(self.terms) == 1 and self.terms[0][1] is None

    def prior_gram(self, X, frames, Y, other):
        """Cov(h(X), h(Y)) under the prior: sum_r gram_r(k_r(X, Y)), (M, M')."""
        return sum(
            frames.mixed(L).gram(_prior_kernel(kernel, X, Y), other.mixed(L))
            for kernel, L in self.terms
        )

    def prior_diagonal(self, X, frames):
        """Var f(x) under the prior, per output: sum_r k_r(x, x) diag(P L_r L_r^T P^T), (N', n)."""
        return sum(
            signal_diag(kernel, X)[:, None] * frames.mixed(L).projector_diagonal()
            for kernel, L in self.terms
        )

    def path_cross(self, a, b):
        """Cov(h(X_a), h(X_b)) of the reduced coordinates of two sets of points,
        from their :meth:`path_factors`: the prior's less what the data explain,
        V_a^T V_b (the sparse posterior's own form is its :meth:`SparsePosterior.path_cross`)."""
        (_, reduced_a), (_, reduced_b) = a.factors, b.factors
        prior = self.prior_gram(a.X, a.frames, b.X, b.frames)
        return prior - reduced_a.T @ reduced_b

    def mean(self, X, frames):
        """The projected posterior mean P(x) E[g(x)], (N', n), normalised units."""
        if self.support.shape[0] == 0:  # the prior
            return np.zeros((X.shape[0], frames.n_outputs))
        return sum(
            frames.mixed(L).project(_cross(kernel, X, self.support) @ weights)
            for (kernel, L), weights in zip(self.terms, self.weights)
        )


class ExactPosterior(LatentPosterior):
    """Exact GP posterior of g from reduced targets z with factored Gram G.

    Parameters
    ----------
    terms : list of (Kernel, ndarray or None)
        The prior's (k_r, L_r) (see :mod:`._output`).
    X_train : ndarray of shape (N, d)
    frames : Frames
        The training frames.
    gram : DenseGram or KroneckerGram
        The factored G.
    alpha : ndarray of shape (R,)
        G^-1 z.
    """

    def __init__(self, terms, X_train, frames, gram, alpha):
        # no data (the prior): nothing to pull back, the mean is zero
        weights = [frames.mixed(L).pullback(alpha) if len(X_train) else None for _, L in terms]
        super().__init__(terms, X_train, weights)
        self.frames, self.gram, self.alpha = frames, gram, alpha
        self.width = max(gram.size, X_train.shape[0])  # reduced targets, or kernel row

    @classmethod
    def prior(cls, terms, n_features):
        """The posterior of no data: the prior of g, of any output dimension.

        Its Gram matrix is an empty Kronecker product whose frame is that of
        every query (frame None): nothing is explained.
        """
        empty = Frames.unconstrained(0, 0)
        return cls(
            terms,
            np.zeros((0, n_features)),
            empty,
            KroneckerGram(np.zeros((0, 0)), 0, None),
            np.zeros(0),
        )

    def _scalar_cross(self, frames):
        """:meth:`KroneckerGram.scalar_cross` where the prior is the paper's P k P, else None."""
        return self.gram.scalar_cross(frames) if self.shared else None

    def _explained(self, X, frames, T):
        """V = L^-1 Cov(z, h(X)): scalar (N, N') when T is not None, else (R, R')."""
        if self.support.shape[0] == 0:  # the prior
            return np.zeros((0, X.shape[0] if T is not None else frames.n_reduced))
        if T is not None:
            return self.gram.whiten(_cross(self.kernel, X, self.support).T)
        return self.gram.whiten(self.prior_gram(X, frames, self.support, self.frames).T)

    def _directions(self, frames, T):
        """Directions w_j = U' q_j and the fractions lam_j of V^T V they lose."""
        m = frames.uniform_dim
        frame = frames.columns[:m]  # U'^T
        TT = T @ T.T
        if np.allclose(TT, np.eye(m), rtol=0, atol=1e-12):  # D' in D: every direction alike
            return frame, np.ones(m)
        lam, Q = np.linalg.eigh(TT)
        return Q.T @ frame, lam

    def path_factors(self, X, frames):
        """(None, V), V = L^-1 Cov(z, h(X)) in reduced form: Cov(h, h') = gram(k) - V^T V'."""
        return None, self._explained(X, frames, None)

    def variance(self, X, frames):
        T = self._scalar_cross(frames)
        V = self._explained(X, frames, T)
        if T is None:  # lift(V^T): the rows of Cov(f(x), z) L^-T
            return self.prior_diagonal(X, frames) - frames.lift_energy(V.T)
        directions, lam = self._directions(frames, T)
        # sum_j (k'' - lam_j |v|^2) w_j^2: the difference first, as it cancels
        k_diag = signal_diag(self.kernel, X)
        remaining = k_diag[:, None] - np.sum(V**2, axis=0)[:, None] * lam[None, :]
        return remaining @ directions**2

    def covariance(self, X, frames):
        T = self._scalar_cross(frames)
        V = self._explained(X, frames, T)
        if T is None:
            return ReducedCovariance(self.prior_gram(X, frames, X, frames) - V.T @ V, frames)
        K = signal_kernel(self.kernel, X)[0]
        directions, lam = self._directions(frames, T)
        VtV = V.T @ V
        scalars, by_value = [], {}
        for value in lam:  # equal fractions share one matrix (and one root)
            scalars.append(by_value.setdefault(value, K - value * VtV))
        return KroneckerCovariance(scalars, directions, len(K))


class SparsePosterior(LatentPosterior):
    """Posterior of g from Titsias' bound: u = h(Z) ~ N(K_uu Sigma^-1 c, K_uu Sigma^-1 K_uu).

    Cov(h) = sum_r gram_r(K_r'' - Q_r'') + E^T E with each term's Nystrom part
    R_r = L_uu,r^-1 K_r,u' (Q_r'' = R_r^T R_r) and E = L_Sigma^-1 H, H the
    terms' k_r(Z, x) C_r(x)^T stacked: the posterior of u. With output
    covariances W_r = L_r L_r^T (g = sum_r L_r h_r) u, Sigma and beta are
    those of the h_r; the frames' coupling C(x) becomes C(x) L_r in term r.
    """

    def __init__(self, terms, Z, L_uus, L_sigma, betas):
        super().__init__(terms, Z, betas)
        self.L_uus, self.L_sigma = L_uus, L_sigma
        self.width = sum(beta.size for beta in betas)  # rows of L_Sigma

    @classmethod
    def of(cls, fit):
        """The posterior of a :class:`~._sparse._bound.SparseFit`."""
        at = fit.at
        return cls(list(zip(at.kernels, at.factors)), at.Z, fit.L_uus, fit.L_sigma, fit.betas)

    def path_factors(self, X, frames):
        """(R, E): Cov(h, h') = sum_r gram_r(k_r - R_r^T R_r') + E^T E', the terms'
        R_r stacked."""
        R, E, _ = self._factors(X, frames)
        return np.vstack(R), E

    def _factors(self, X, frames):
        """([R_r], E, [mixed_r]) at X, ``mixed_r`` the frames with the coupling C(x) L_r."""
        Rs, Hs, mixed = [], [], []
        for (kernel, L), L_uu in zip(self.terms, self.L_uus):
            mixed.append(frames.mixed(L))
            K_ux = _cross(kernel, self.support, X)
            Rs.append(solve_triangular(L_uu, K_ux, lower=True, check_finite=False))
            # rows (p, a), columns: reduced coordinates b of the query points
            H = K_ux[:, None, mixed[-1].owner] * mixed[-1].coupling.T[None, :, :]
            Hs.append(H.reshape(H.shape[0] * H.shape[1], H.shape[2]))
        E = solve_triangular(self.L_sigma, np.vstack(Hs), lower=True, check_finite=False)
        return Rs, E, mixed

    def path_cross(self, a, b):
        (R_a, E_a), (R_b, E_b) = a.factors, b.factors
        prior = 0.0
        for (kernel, L), term in zip(self.terms, self._term_rows()):
            K = _cross(kernel, a.X, b.X) - R_a[term].T @ R_b[term]
            prior = prior + a.frames.mixed(L).gram(K, b.frames.mixed(L))
        return prior + E_a.T @ E_b

    def _term_rows(self):
        n_u = len(self.support)
        return [slice(r * n_u, (r + 1) * n_u) for r in range(len(self.terms))]

    def variance(self, X, frames):
        Rs, E, mixed = self._factors(X, frames)
        prior = sum(
            (signal_diag(kernel, X) - np.sum(R**2, axis=0))[:, None] * frame.projector_diagonal()
            for (kernel, _), R, frame in zip(self.terms, Rs, mixed)
        )
        return prior + frames.lift_energy(E.T)

    def covariance(self, X, frames):
        Rs, E, mixed = self._factors(X, frames)
        prior = sum(
            frame.gram(signal_kernel(kernel, X)[0] - R.T @ R, frame)
            for (kernel, _), R, frame in zip(self.terms, Rs, mixed)
        )
        return ReducedCovariance(prior + E.T @ E, frames)


@dataclass
class Query:
    """What predicting at X needs once: X, the frames and the prior mean there."""

    X: np.ndarray
    frames: Frames
    prior_mean: np.ndarray  # mu(X), unprojected, (N', n)
    one_dimensional: bool  # y was 1-D: outputs are squeezed


@dataclass
class FieldPosterior:
    """The posterior (or prior) of the admissible field f, in the units of y.

    ``n_outputs`` is None for a prior whose dimension comes from the
    constraint or prior mean at the query points.
    """

    latent: LatentPosterior
    constraint: object
    metric: object
    prior_mean_func: object
    n_outputs: int | None
    one_dimensional: bool
    offset: np.ndarray | float = 0.0  # y_mean, normalised targets' mean (joins the prior mean)
    scale: np.ndarray | float = 1.0  # one per output without a constraint
    # the unfitted prior's: check(n_outputs) refuses its output covariance for a
    # query's number of outputs as a fit would (a rank above it, a W of another size)
    check: object = None
    uncorrelated: bool = True  # the output covariance's structure keeps W diagonal

    @property
    def independent(self):
        """The outputs are independent GPs (no constraint, a structure of diagonal
        W's): scikit-learn's layouts apply."""
        return self.constraint is None and self.uncorrelated

    def at(self, X):
        """Evaluate the frames and the prior mean at X (callables see a copy of X)."""
        n_outputs, one_dimensional = self.n_outputs, self.one_dimensional
        if n_outputs is None and self.constraint is None:  # a prior: as wide as its mean
            width = (
                1
                if self.prior_mean_func is None
                else _call(self.prior_mean_func, "prior_mean", X).shape[1:]
            )
            n_outputs, one_dimensional = (1, True) if width in (1, ()) else (width[0], False)
        frames = frames_at(X, n_outputs, self.constraint, self.metric)[0]
        if self.check is not None:
            self.check(frames.n_outputs)
        mu = evaluate_prior_mean(self.prior_mean_func, X, frames.n_outputs)
        return Query(X, frames, mu, one_dimensional)

    def mean(self, q):
        frames = q.frames
        fixed = frames.particular + frames.project(q.prior_mean + self.offset)
        return fixed + self.scale * self.latent.mean(q.X, frames)

    @property
    def width(self):
        """Columns of the cross-covariance a query point needs (for block sizes)."""
        return self.latent.width

    def variance(self, q):
        return self.latent.variance(q.X, q.frames) * self.scale**2

    def std(self, q):
        var = self.variance(q)
        prior = np.abs(self.latent.kernel.diag(q.X))
        tolerance = 1e-8 * max(np.max(prior, initial=0), 1.0) * np.max(self.scale) ** 2
        if np.any(var < -tolerance):
            warn("Predicted variances smaller than 0. Setting those variances to 0.")
        return np.sqrt(np.maximum(var, 0))

    def covariance(self, q):
        """The joint covariance, sample-major (N' n, N' n), in the units of y."""
        scales = np.tile(np.broadcast_to(self.scale, (q.frames.n_outputs,)), q.X.shape[0])
        return self.latent.covariance(q.X, q.frames).dense() * np.outer(scales, scales)

    def covariance_per_output(self, q):
        """Each output's covariance with itself, (N', N', n), in the units of y."""
        cov = self.latent.covariance(q.X, q.frames)
        if isinstance(cov, KroneckerCovariance):
            blocks = cov.per_output()
        else:
            n_points, n = q.X.shape[0], q.frames.n_outputs
            dense = cov.dense().reshape(n_points, n, n_points, n)
            blocks = np.stack([dense[:, a, :, a] for a in range(n)], axis=2)
        return blocks * np.broadcast_to(self.scale, (q.frames.n_outputs,)) ** 2

    def path_terms(self, q):
        """The :class:`PathTerms` of the query points, for a sample path."""
        frames = q.frames
        lift = frames.lift(np.eye(frames.n_reduced)) * np.reshape(self.scale, (1, -1, 1))
        factors = self.latent.path_factors(q.X, frames)
        rows = lift.shape[0] * lift.shape[1]  # N' n, also when n_reduced = 0 (D_q = {0})
        return PathTerms(q.X, frames, factors, self.mean(q), lift.reshape(rows, frames.n_reduced))

    def path_cross(self, a, b):
        return self.latent.path_cross(a, b)

    def prior_variance(self, q):
        """The largest prior variance of g (normalised units) at the query points."""
        return max(
            float(np.max(signal_diag(kernel, q.X), initial=0.0))
            * (1.0 if L is None else float(np.max(np.sum(L**2, axis=1))))
            for kernel, L in self.latent.terms
        )

    def draws(self, q, rng, n_samples):
        """Zero-mean draws of f, (N', n, n_samples), in the units of y."""
        scale = np.reshape(self.scale, (-1, 1))
        return scale * self.latent.covariance(q.X, q.frames).sample(rng, n_samples)
