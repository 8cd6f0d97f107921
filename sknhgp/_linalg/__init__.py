"""Linear algebra of the model: Gram operators and their factors, the likelihood, the noise
and the kernel's derivatives, and the output covariance's terms.
"""
