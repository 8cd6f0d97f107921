"""The training rows of the sparse bound: what it reads of each point, summed in blocks."""

import threading
from contextlib import contextmanager
from dataclasses import dataclass, fields
from functools import reduce

import numpy as np
from sklearn.utils import gen_batches

from ._bound import Arena, Kept


def block_rows(n_inducing):
    """Rows per block: a block's cross kernel is about 8 MB (2^20 entries), so that
    its products are large enough for BLAS (and few: each is a synchronisation
    of BLAS's threads, costly on a loaded machine), and at least 1024 rows."""
    return max(1024, 2**20 // max(n_inducing, 1))


def pair_entries(frames):
    """The entries P_i[a, b] (C_i^T C_i with a metric), a <= b, shape (pairs, N)."""
    first, second = np.triu_indices(frames.n_outputs)
    return frames.coupling_gram()[:, first, second].T


def pair_mix(R, diagonal, rtol=1e-13):
    """The (pairs, r) mix of the pairs' entries: entries = mix @ functions, the
    r functions nonnegative, from the R factor of any QR of
    ``pair_entries(basis).T`` (of all points, or stacked from blocks: a
    tall-skinny QR); ``diagonal`` marks the pairs (a, a). The dropped singular
    values are below ``rtol`` of the largest.

    An orthonormal basis Q of the row space has functions f = Q^T e_i of either
    sign. Among them is the trace tr P_i = t . f (t = Q^T diagonal), which is
    dim D_q = m_i, and |f_r| <= |e_i| <= |P_i|_F = sqrt(m_i) <= m_i for a
    projector: so the trace and f_r + 2 tr P_i >= m_i (the largest |t_r|
    replaced by the trace; 2 keeps rounding from changing a sign) are
    nonnegative functions, and every weighted Gram of the bound is a
    symmetric product (see :func:`~._bound.weighted_grams`), half the
    multiply-adds of the general one. (With a metric the entries need not
    keep this bound; the Grams of functions that change sign stay general.)
    """
    _, s, Vt = np.linalg.svd(R)
    rank = int(np.sum(s > rtol * s[0])) if s.size and s[0] > 0 else 0
    Q = Vt[:rank].T
    if rank == 0:
        return Q
    t = Q.T @ diagonal
    T = np.eye(rank) + 2.0 * t  # row r: f_r + 2 tr P
    T[np.argmax(np.abs(t))] = t  # and the trace itself: T stays invertible
    return Q @ np.linalg.inv(T)


def pair_functions(mix, entries):
    """The functions of :func:`pair_mix` at the points of ``entries``: mix^+ entries."""
    return np.linalg.pinv(mix) @ entries


def _pair_weights(frames):
    """The entries of P_i as mix @ functions: (first, second, mix, functions).

    ``functions`` has one row per independent function of i among the
    n (n + 1) / 2 pairs (a, b) = (first, second), a <= b, each nonnegative
    (see :func:`pair_mix`): the rolling disk's P(q) has 7 nonzero pairs spanned
    by 5 functions of phi (1, cos, sin, cos 2phi, sin 2phi). Each row costs one
    symmetric (M_u x N)(N x M_u) product, the bound's dominant cost, so this is
    the fewest products that give sum_i D_i (a_i a_i^T) P_i[a, b] for every pair.
    """
    first, second = np.triu_indices(frames.n_outputs)
    entries = pair_entries(frames)
    mix = pair_mix(np.linalg.qr(entries.T, mode="r"), first == second)
    return first, second, mix, pair_functions(mix, entries)


@dataclass
class BoundRows:
    """Training points as the bound reads them, per point, in normalised units.

    The bound and its gradient are sums over training points of terms in
    these arrays and in the kernel between the points and Z, so each block of
    rows, in this process or on a dask worker, contributes on its own.
    """

    X: np.ndarray  # (B, d)
    noise_floor: np.ndarray  # alpha_i, (B,)
    m: np.ndarray  # dim D_q, (B,)
    rank: np.ndarray  # rank A(q_i), (B,)
    traces: np.ndarray  # tr C_i C_i^T: the reduced prior variance per unit of k, (B,)
    V: np.ndarray  # C_i^T z_i, ambient (B, n)
    z_energy: np.ndarray  # |z_i|^2, (B,)
    off_energy: np.ndarray  # |(I - P_i) r_i|^2, (B,)
    functions: np.ndarray  # the independent functions of the entries of P_i, (r, B)

    @classmethod
    def from_training(cls, X, training, noise_floor, functions):
        """The rows of X and its :class:`~sknhgp._gp._training.Training`, with the
        ``functions`` of the entries of P_i there (see :func:`_pair_weights`)."""
        frames, z = training.frames, training.targets
        return cls(
            X,
            noise_floor,
            frames.n_outputs - frames.rank,
            frames.rank,
            np.sum(frames.coupling_frames**2, axis=(1, 2)),
            frames.pullback(z),
            np.bincount(frames.owner, z**2, minlength=frames.n_points),
            training.off_energy,
            functions,
        )

    def __getitem__(self, rows):
        return BoundRows(
            *(getattr(self, f.name)[rows] for f in fields(self) if f.name != "functions"),
            self.functions[:, rows],
        )


def add_statistics(first, second):
    """The sum of two dicts of statistics, key by key."""
    return {key: first[key] + second[key] for key in first}


class InMemoryRows:
    """The training rows of this process, summed over in blocks of ``block`` rows;
    ``pairs`` is (first, second, mix) of :func:`_pair_weights`."""

    def __init__(self, rows, pairs, block=1024):
        self.rows, self.pairs, self.block = rows, pairs, block
        self._arena = None  # (thread, the blocks' arrays), inside reusing()

    @classmethod
    def of(cls, X, training, noise_floor, block=1024):
        first, second, mix, functions = _pair_weights(training.frames)
        return cls(
            BoundRows.from_training(X, training, noise_floor, functions),
            (first, second, mix),
            block,
        )

    @property
    def min_noise_floor(self):
        return float(np.min(self.rows.noise_floor, initial=np.inf))

    @contextmanager
    def reusing(self):
        """Every evaluation meanwhile, in this thread, fills the same arrays (see
        :class:`Arena`); they are released when it ends. An optimiser that
        evaluates in other threads too gets fresh arrays there."""
        self._arena = (threading.get_ident(), Arena())
        try:
            yield
        finally:
            self._arena = None

    def _arena_of_this_thread(self):
        owner, arena = self._arena or (None, None)
        return arena if owner == threading.get_ident() else Arena()

    def total(self, statistics):
        """sum over blocks of rows of ``statistics(rows)`` (a dict of arrays)."""
        blocks = gen_batches(len(self.rows.X), self.block)
        return reduce(add_statistics, (statistics(self.rows[rows]) for rows in blocks))

    def total_then(self, first, solve, second):
        """(sums of ``first``, ``solve(those sums)``, sums of ``second(rows, solved)``);
        what ``first`` keeps of a block (see :class:`Kept`) goes to ``second``."""
        blocks = list(gen_batches(len(self.rows.X), self.block))
        arena = self._arena_of_this_thread()
        widths = [rows.stop - rows.start for rows in blocks]
        kept = Kept(widths, arena)
        firsts = (first(self.rows[rows], keep=kept, block=i) for i, rows in enumerate(blocks))
        sums = reduce(add_statistics, firsts)
        solved = solve(sums)
        seconds = (
            second(self.rows[rows], solution=solved, kept=kept.take(index), arena=arena)
            for index, rows in enumerate(blocks)
        )
        return sums, solved, reduce(add_statistics, seconds)
