"""The bottom layer: the user's callables, arrays and the private scikit-learn APIs.

Nothing here knows of Gaussian processes or constraints.
"""
