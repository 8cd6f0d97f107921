"""The Gaussian processes: training data, parameters and their optimiser, posteriors and
sample paths, the estimator shell, and the exact, adapted and sparse estimators.
"""
