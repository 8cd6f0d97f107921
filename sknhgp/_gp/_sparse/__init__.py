r"""A sparse nonholonomic GP: Titsias' collapsed bound with inducing points.

The latent field is f = P g with g ~ GP(0, k I_n) (P_M with a metric). Inducing variables are the
values u = g(Z) at M_u inducing inputs Z in configuration space, so
Cov(u) = K_uu (x) I_n and Cov(u, z_i) = k(Z, q_i) C_i^T (C_i = U_i^T without a
metric, see sknhgp._geometry._frames). The Nystrom
approximation of the reduced Gram matrix is then the exact one with the scalar
kernel replaced by Q = K_fu K_uu^{-1} K_uf, and the collapsed bound (Titsias,
2009; GPflow's SGPR) is

    F = log N(z | 0, Q_NH + S) - 1/2 sum_i tr(C_i C_i^T) (k(q_i, q_i) - Q_ii) / s_i^2
        + (the exact off-distribution term),

computed through the (M_u n) x (M_u n) matrix

    Sigma = K_uu (x) I_n + sum_i s_i^-2 (k_i k_i^T) (x) C_i^T C_i,    k_i = k(Z, q_i),

in blocks of training points: O(N r M_u^2) time, where r <= n (n + 1) / 2 is the
number of independent functions among the entries of P(q) (see _pair_weights),
and O(M_u^2 n^2 + r M_u B) memory (factored in whitened form, see sparse_bound).
The posterior mean of g is k(x, Z) beta with beta = Sigma^{-1} c,
c = sum_i s_i^-2 k_i (C_i^T z_i)^T, and predictions are projected at the query
points, so they are admissible whatever the approximation.

The modules, top-down: ``_estimator`` (the scikit-learn estimator), ``_online``
(partial_fit), ``_distributed`` (dask arrays of rows), ``_model`` (the bound as the
optimiser sees it), ``_rows`` (the training rows, summed in blocks) and ``_bound``
(the bound and its gradient).
"""
