"""What the discovery's data can tell: exact repeats, and components within the noise."""

import numpy as np

from .._core._warn import warn


def warn_quiet_rows(coefficients, quiet, y, sigma, names):
    """Warn where a found row reads a velocity component within the noise: the data
    cannot tell such a relation from the component's not being excited, and one
    noise level for components of different units (mm/s beside rad/s) makes a
    moving component look quiet."""
    involved = [j for j in quiet if np.any(coefficients[:, j] != 0)]
    if not involved:
        return
    rms = np.sqrt(np.mean(y**2, axis=0))
    warn(
        f"the discovered constraint involves {', '.join(names[j] for j in involved)}, whose "
        f"RMS ({', '.join(f'{rms[j]:.3g}' for j in involved)}) is within the noise "
        f"(sigma = {sigma:.3g}; the components' RMS range from {rms.min():.3g} to "
        f"{rms.max():.3g}): the data cannot tell it from that component's not being "
        "excited. If y's components are in different units (e.g. mm/s beside rad/s), "
        "give them in comparable units: the noise model has one level for all."
    )


def without_repeats(X, y, notes):
    """X and y without the samples that repeat an earlier one exactly (state and
    velocity: a log given twice, a message recorded twice), noted and warned.
    Two noisy measurements are never equal; kept, the repeats read as noise-free
    data, the noise estimate collapses and no relation passes its test."""
    _, first = np.unique(np.hstack([X, y]), axis=0, return_index=True)
    if len(first) == len(X):
        return X, y
    kept = np.sort(first)
    note = (
        f"{len(X) - len(kept)} of {len(X)} samples repeat an earlier one exactly (state "
        "and velocity) and were dropped: repeats would read as noise-free data"
    )
    notes.append(note)
    warn(note)
    return X[kept], y[kept]
