"""The normalisation of ``normalize_y``: an offset and a scale that commute with the constraint.

The offset is the constant c whose projection best explains the residual
r = y - f_p - P mu in least squares,

    c = argmin sum_i ||r_i - P_i c||^2,  (sum_i P_i^T P_i) c = sum_i P_i^T r_i,

(P_i = P(q_i), or P_M(q_i) with a metric; the minimum-norm solution where D_q
never spans a direction). It joins the prior mean, so the prior mean of f is
P(q) c. Where every point shares one frame P the equations are
P^T P c = P^T mean(r): without a constraint (P = I) c is the per-output mean of
r, scikit-learn's centring; for an orthogonal P it is P mean(r), and for an
oblique P_M (a constant metric) not the mean at all. Where the frames turn
with q (the disk's P(q) turns with phi) the mean of r is not the offset
either: for the disk it halves the prior rolling rate.
A single scale, the RMS of the centred residual over all outputs, divides every
output (a per-output scale would rotate D_q); without a constraint each output
has its own, its std, as in scikit-learn. A scale at the rounding of the
centring (at most 256 eps of the residual's peak: a constant's std comes out at
a few ulps, not 0) is 1, as scikit-learn's zero scale is; so is the scale of
samples whose parts in D_q the offset explains exactly (one sample: the
coordinates of D_q at the samples are no more than the offset's independent
directions, the rank of sum_i P_i^T P_i).

Both are functions of sums over the samples (:func:`offset_sums`,
:func:`square_sums`), so :func:`normalisation` is one rule for the in-memory
fit, which sums one chunk, and the distributed fit, which adds the sums of every
chunk. The sums are taken in units of a power of two at the residual's peak:
dividing by it is exact, so they neither overflow nor underflow, and with one
frame everywhere the offset is the residual's mean to the last bit.
"""

import numpy as np

from ._validation import checked_rms

# spreads up to this fraction of the residual's peak are rounding: no scale
_ROUNDING = 256 * np.finfo(float).eps


def one_frame(frames):
    """P of every point where all points share one frame; False if they do not
    (None without points). Chunks combine with :func:`same_frame`."""
    if frames.n_points == 0:
        return None
    return frames.projector()[0] if frames.shared else False


def same_frame(first, second):
    """The frame two sets of points share (see :func:`one_frame`)."""
    if first is None or second is None:
        return second if first is None else first
    if first is False or second is False or not np.array_equal(first, second):
        return False
    return first


def offset_sums(frames, residual, unit, shared):
    """The sums over these points that give the offset, in units of ``unit``:
    of the residual where every point shares one frame, else the normal equations."""
    residual = residual / unit
    if shared:
        return {"sum": residual.sum(axis=0), "dims": frames.n_reduced}
    P = frames.projector()
    return {
        "normal": np.einsum("ikn,ikl->nl", P, P),
        "right": np.einsum("ikn,ik->n", P, residual),
        "dims": frames.n_reduced,
    }


def square_sums(centred, unit):
    """The sums of squares of the centred residual per output, in units of ``unit``."""
    return np.sum((centred / unit) ** 2, axis=0)


def normalisation(peak, frame, n_samples, summed_offsets, summed_squares, per_output):
    """(offset, scale) of samples whose residual has this ``peak`` and ``frame``.

    ``summed_offsets(unit, shared)`` is the sum of :func:`offset_sums` over the
    samples, ``summed_squares(offset, unit)`` that of :func:`square_sums` of the
    residual centred by ``offset``; ``per_output``: one scale per output (no
    constraint) rather than one for all.
    """
    finite = bool(np.isfinite(peak))
    unit = float(np.ldexp(1.0, int(np.frexp(peak)[1]))) if finite and peak > 0 else 1.0
    # huge targets overflow to inf: their mean is inf, which the scale's check names
    sums = summed_offsets(unit, frame is not False or not finite)
    fitted = None  # the offset's independent directions in D_q, where known
    if "sum" in sums:
        offset = unit * (sums["sum"] / n_samples)
        if finite and frame is not None and not np.array_equal(frame, np.eye(len(frame))):
            # one frame P: P^T P c = P^T mean(r), minimum norm
            offset = np.linalg.lstsq(frame.T @ frame, frame.T @ offset, rcond=None)[0]
        fitted = np.linalg.matrix_rank(frame) if isinstance(frame, np.ndarray) else None
    else:
        offset = unit * np.linalg.lstsq(sums["normal"], sums["right"], rcond=None)[0]
        fitted = np.linalg.matrix_rank(sums["normal"])
    if not per_output and fitted is not None and fitted >= sums["dims"]:
        # the offset explains every sample's part in D_q (one sample): what is
        # left is noise outside D_q, which says nothing of the size of f
        return offset, 1.0
    squares = summed_squares(offset, unit)
    # a spread at the rounding of the centring (a constant's mean is off by a few
    # ulps) is no spread: dividing by it would blow that rounding up to O(1)
    rounding = _ROUNDING * peak if finite else 0.0
    if per_output:  # scikit-learn's scale per output
        scale = np.array([checked_rms(unit * np.sqrt(s / n_samples)) for s in squares])
        return offset, np.where(scale <= rounding, 1.0, scale)
    scale = checked_rms(unit * np.sqrt(squares.sum() / (n_samples * squares.size)))
    return offset, 1.0 if scale <= rounding else scale
