"""Readable equations of the discovered rows and basis vectors."""

import numpy as np


def _combination(terms, digits=3):
    """ "x' - 0.769 cos(phi)*theta'" from (coefficient, term) pairs, the term "" being 1.

    A coefficient is left out only when it is +-1 (to rounding): the discovery
    fixes those, and a fitted 0.998 stays visible."""
    parts = []
    for c, term in terms:
        magnitude = "" if np.isclose(abs(c), 1.0, rtol=1e-9, atol=0) else f"{abs(c):.{digits}g}"
        parts.append(
            ("- " if c < 0 else "+ ") + (" ".join(p for p in (magnitude, term) if p) or "1")
        )
    text = " ".join(parts)
    return "0" if not parts else text[2:] if text.startswith("+ ") else "-" + text[2:]


def _format_vector(vector, term_names):
    """'(cos(phi), sin(phi), 0)' from the coefficients (n, L) of a vector field."""
    components = [
        _combination(
            (c[i], "" if term_names[i] == "1" else term_names[i]) for i in np.flatnonzero(c)
        )
        for c in vector
    ]
    return "(" + ", ".join(components) + ")"


def _format(row, velocity_names, term_names):
    """ "x' - 0.769 cos(phi)*theta' = 0" from a row of coefficients (n, L)."""
    nonzero = zip(*np.nonzero(np.abs(row) > 1e-12 * np.abs(row).max()))
    terms = [
        (
            row[j, i],
            velocity_names[j] if term_names[i] == "1" else f"{term_names[i]}*{velocity_names[j]}",
        )
        for j, i in nonzero
    ]
    return _combination(terms) + " = 0"
