"""NonholonomicGPRegressor: exact GP regression with the nonholonomic kernel.

The model (GPflow's GPR for the nonholonomic kernel): the exact log marginal
likelihood of the reduced targets (see _likelihood), its gradient in the
kernel's hyperparameters and in the learned constants of the constraint and
metric (see _constant_gradient), and the exact posterior (see _posterior).
"""

from functools import partial

import numpy as np

from .._core._commit import all_or_nothing
from .._linalg._gram import dense_factor
from .._linalg._kernel_gradient import contract
from .._linalg._likelihood import exact_likelihood
from .._linalg._noise import signal_kernel, white_noise
from ._constant_gradient import constant_gradient, geometry_derivatives
from ._exact_online import partial_fit_attributes
from ._model import Inference, Model
from ._posterior import ExactPosterior
from ._projected import BaseProjectedGP


class ExactModel(Model):
    """The exact likelihood of ``data`` as a function of the packed parameter vector.

    Parameters
    ----------
    data : TrainingData
    parameters : Parameters
        The packing: kernel theta, then the learned constants.
    """

    def _evaluate(self, vector, eval_gradient):
        unpacked = self.parameters.unpack(vector)
        training = self.training
        if self.parameters.constants:
            training = self.data.in_frames(unpacked.constraint, unpacked.metric)
        noise_var, noise_grad = white_noise(unpacked.kernel)
        X = self.data.X
        kernels = unpacked.prior.kernels
        terms = [
            (training.frames.mixed(L), signal_kernel(kernel, X)[0])
            for kernel, L in unpacked.prior.terms()
        ]
        learns_outputs = eval_gradient and not unpacked.prior.shared
        fit = exact_likelihood(
            terms,
            noise_var + self.data.noise_floor,
            training.targets,
            training.off_energy,
            [partial(contract, k, X, K=K) for k, (_, K) in zip(kernels, terms)]
            if eval_gradient
            else None,
            noise_grad,
            # the gradients in the constants and in W read all of G^-1
            full_inverse=bool(self.parameters.constants) or learns_outputs,
        )
        return unpacked, training, terms, fit

    def objective(self, vector, eval_gradient=False):
        """The log marginal likelihood at ``vector`` (and its gradient)."""
        unpacked, training, terms, fit = self._evaluate(vector, eval_gradient)
        if not eval_gradient:
            return fit.log_likelihood
        # d lml / d L_r = Gamma_r L_r (see DenseGram.output_weights)
        factors = [
            None if L is None else fit.gram.output_weights(fit.alpha, frames, fit.inverse, K) @ L
            for (frames, K), L in zip(terms, unpacked.prior.factors())
        ]
        sizes = np.cumsum([k.theta.size for k in unpacked.prior.kernels])[:-1]
        gradient = unpacked.prior.gradient(np.split(fit.gradient, sizes), factors)
        if self.parameters.constants:
            constants = self._constant_gradient(unpacked, training, fit, terms)
            gradient = np.concatenate([gradient, constants])
        return fit.log_likelihood, gradient

    def _constant_gradient(self, unpacked, training, fit, terms):
        """d log marginal likelihood / d constants (see _constants)."""
        A, b, M = training.values
        derivatives = [
            (dP, df / self.data.scale)
            for dP, df in geometry_derivatives(
                self.parameters.constants,
                unpacked.constraint,
                unpacked.metric,
                self.data.X,
                A,
                b,
                M,
                training.frames,
            )
        ]
        noise = white_noise(unpacked.kernel)[0] + self.data.noise_floor
        W = [None if L is None else L @ L.T for L in unpacked.prior.factors()]
        return constant_gradient(
            training.frames,
            [(K, W_r) for (_, K), W_r in zip(terms, W)],
            fit.alpha,
            fit.gram.expand(fit.inverse),
            training.residual,
            training.mean,
            noise,
            derivatives,
        )

    def infer(self, vector):
        """The :class:`~._model.Inference` of the exact posterior at ``vector``,
        with ``L_`` and ``alpha_``."""
        unpacked, training, _, fit = self._evaluate(vector, False)
        latent = ExactPosterior(
            unpacked.prior.terms(), self.data.X, training.frames, fit.gram, fit.alpha
        )
        if not all(np.all(np.isfinite(w)) for w in latent.weights if w is not None):
            raise np.linalg.LinAlgError("the posterior weights are not finite")
        alpha = fit.alpha
        if unpacked.constraint is None:  # scikit-learn's layout: one column per output
            alpha = alpha.reshape(self.data.Y.shape)
        return Inference(
            unpacked,
            latent,
            fit.log_likelihood,
            self.off_distribution(training, unpacked.kernel),
            {"L_": fit.gram.L, "alpha_": alpha},  # L is None when factored by direction
        )


class NonholonomicGPRegressor(BaseProjectedGP):
    r"""Gaussian process regression of vector fields that obey A(q) f(q) = 0.

    The prior is the nonholonomic kernel
    :math:`K_{NH}(q, q') = P(q)\, k(q, q')\, P(q')`, with the scalar kernel
    :math:`k` given by ``kernel`` and :math:`P(q) = I - A(q)^+ A(q)` the
    orthogonal projector onto the constraint distribution
    :math:`D_q = \ker A(q)`. Every function of its RKHS, hence the posterior
    mean, every posterior sample and the posterior covariance, is admissible:
    :math:`A(q) f(q) = 0` for every q, to rounding.

    Observations are :math:`y_i = f(q_i) + \eta_i`,
    :math:`\eta_i \sim N(0, \sigma^2 I_n)` in the ambient space. The part of
    :math:`y_i` outside :math:`D_{q_i}` is pure noise and enters the likelihood,
    so :math:`\sigma^2` is learned from it too.

    Inference is done in reduced coordinates: with an orthonormal basis
    :math:`U(q)` of :math:`D_q` (``n x m``), the Gram matrix has blocks
    :math:`k(q_i, q_j) U_i^T U_j` and size ``(N m) x (N m)``, never
    ``(N n) x (N n)``. Where every point shares one basis (``constraint=None``,
    or A constant in q) it is the Kronecker product ``K (x) I_m`` and a single
    ``N x N`` Cholesky serves all outputs.

    Parameters
    ----------
    kernel : sklearn.gaussian_process.kernels.Kernel, default=None
        The scalar kernel k. ``None`` means ``ConstantKernel(1.0) * RBF(1.0)``.
        Its hyperparameters are optimised during fit unless ``optimizer=None``.
        A ``WhiteKernel`` term (``C * RBF + WhiteKernel``) is read as the
        variance :math:`\sigma^2` of the ambient observation noise: it is added
        to every observed coordinate, not projected, and it is not part of the
        latent field whose std, covariance and samples ``predict`` and
        ``sample_y`` return.
    constraint : callable, default=None
        ``constraint(X) -> A`` of shape (n_samples, n_constraints, n_outputs),
        evaluated on the validated array X this estimator receives (after any
        transformer in a pipeline). ``None`` means unconstrained: the standard
        vector-valued GP with kernel ``k(q, q') I``. A need not have full row
        rank and its rank may change with q: the rank of each A(q) is that of
        an SVD with tolerance ``max(k, n) * eps * s_max`` (as
        :func:`numpy.linalg.matrix_rank`). For affine constraints
        A(q) f(q) = b(q) (acceleration-level constraints, for instance) return
        the pair ``(A, b)``, b of shape (n_samples, n_constraints): the model is
        then f = A^+ b + P g, a particular solution plus the projected GP, and
        the mean and every sample satisfy A f = b (least squares where b is not
        in the range of A). Use a module-level function, a
        :func:`functools.partial` or an instance of a callable class so that
        the estimator survives ``clone``, ``pickle`` and ``joblib``. An
        instance of a :class:`~sknhgp.constraints.Parametric` subclass has
        constants (a wheel radius) that are learned with the kernel's
        hyperparameters, on a fitted copy ``constraint_``.
    metric : callable, default=None
        ``metric(X) -> M`` of shape (n_samples, n_outputs, n_outputs),
        symmetric positive definite: a mass matrix, for Gauss' principle of
        least constraint. The projector is then the M-orthogonal
        :math:`P_M = I - M^{-1} A^T (A M^{-1} A^T)^+ A`, so that the model
        is f = f_p + P_M g, the constrained accelerations of free
        accelerations g; its range is still D_q and inference still runs in
        the reduced coordinates (with Gram blocks
        :math:`k\, C_i C_j^T`, :math:`C = (U^T M U)^{-1} U^T M`). The
        particular solution of affine constraints becomes
        :math:`M^{-1} A^T (A M^{-1} A^T)^+ b`. Only the direction of M matters,
        not its scale. ``None`` is the Euclidean projector. Ignored without a
        constraint. A :class:`~sknhgp.constraints.Parametric` metric has its
        constants (an inertia ratio) learned, as the constraint's.
    prior_mean : callable, default=None
        ``prior_mean(X) -> mu`` of shape (n_samples, n_outputs): a nominal model
        whose residual the GP learns. The prior mean of f is its projection
        :math:`P(q) \mu(q)`, so predictions stay admissible even where the
        nominal model is not.
    alpha : float or ndarray of shape (n_samples,), default=1e-10
        Variance added to the ambient noise of every training observation, as
        in :class:`~sklearn.gaussian_process.GaussianProcessRegressor`; it also
        keeps the Gram matrix positive definite.
    optimizer : "fmin_l_bfgs_b", callable or None, default="fmin_l_bfgs_b"
        Maximises the log marginal likelihood over the kernel's
        log-hyperparameters (and the learned constants of a
        :class:`~sknhgp.constraints.Parametric` constraint or metric) with its
        analytic gradient. A callable is called
        as ``optimizer(obj_func, initial_theta, bounds=bounds)`` and returns
        ``(theta_opt, func_min)``; ``obj_func(theta, eval_gradient=True)``
        returns the negative log marginal likelihood and its gradient. Where
        the likelihood is undefined (a Gram matrix that does not factor)
        ``obj_func`` returns a value above every one of the run so far, with a
        zero gradient, so that a line search steps back. Runs (restarts, other
        starts) are ranked by the likelihood evaluated again at each
        ``theta_opt``: ``func_min`` is not used. ``None`` keeps the given
        hyperparameters.
    n_restarts_optimizer : int, default=0
        Further optimiser runs from log-uniform draws inside the bounds.
    normalize_y : bool, default=False
        Centre and scale the targets in a way that commutes with the
        constraint: the constant c whose projection best explains the
        residual ``r = y - f_p - P mu`` in least squares,
        ``(sum_i P_i^T P_i) c = sum_i P_i^T r_i``, joins the prior mean (which
        is then ``P(q) c``), and a single scale, the RMS of the centred
        residual over all outputs, divides every output. A per-output scale
        would rotate D_q and break A f = 0. Without a constraint this is
        scikit-learn's normalisation exactly: each output's mean and std.
    copy_X_train : bool, default=True
        Store a copy of the training data rather than a reference.
    n_targets : int, default=None
        The number of outputs, as in scikit-learn: the unfitted prior
        predicts that many (with a constraint they must be its n), and
        :meth:`fit` checks y against it. ``None``: one output for the prior
        without a constraint, else the constraint's n.
    random_state : int, RandomState instance or None, default=None
        Draws the optimiser's restart points.
    verbose : int, default=0
        1 prints the result of each optimiser run (its log marginal
        likelihood, evaluations and time); 2 also every evaluation.
    output_covariance : {"shared", "diagonal", "full", "independent", "pooled"}, int, ndarray or list, default="shared"
        The covariance W of the outputs of the latent field g, so that the
        prior is :math:`K_{NH}(q, q') = P(q)\, [\sum_r k_r(q, q') W_r]\, P(q')`
        (the intrinsic and linear models of coregionalisation inside the
        projection; the reduced Gram matrix has blocks
        :math:`k_r\, C_i L_r L_r^T C_j^T`, never ambient ones).
        ``"shared"`` is the paper's :math:`W = I`: one signal variance and one
        set of length scales for every output. ``"diagonal"`` learns a scale
        per output, ``"full"`` any positive definite W (its Cholesky factor),
        an int r a W of rank r, all by the marginal likelihood with its
        closed-form gradient, starting from W = I. ``"independent"`` gives
        every output a scalar kernel of its own: n terms
        :math:`k_a(q, q')\, w_a e_a e_a^T`, each copy of ``kernel`` with its own
        length scales and w_a learned (without a constraint: one GP per
        output, as independent scikit-learn GPs but with one shared noise).
        Its optimiser runs from the given kernel's copies and from the
        optimum of the shared model (fitted first, from ``kernel``), the
        per-output model's point that is the shared one, and keeps the
        better: with L-BFGS-B its likelihood is never below the shared model's.
        ``"pooled"`` is ``"independent"`` with a shared term beside it: a
        term of ``kernel`` with a learned diagonal W, what the outputs have
        in common, and n terms of copies of its signal part, what each has
        alone (n + 1 kernels); its optimiser also runs from the shared term's
        optimum, the own terms faint (w_a = 1e-2), and keeps the better.
        With one output both parts are one GP: use ``"shared"``.
        An (n, n) array is a fixed W. A list gives one term each (the linear model of
        coregionalisation): an entry is one of the above, or a pair
        ``(structure, kernel)`` with a scalar kernel of its own; terms without
        one get a copy of ``kernel`` without its WhiteKernel, the r-th with its
        length scales multiplied by 3**r (so that the terms differ). The
        noise belongs to the first term's kernel, ``kernel`` (a first entry
        with a kernel of its own needs ``kernel=None``). Where every term after
        the first has a learned W, the optimiser also runs from the optimum of
        the first term alone (fitted first), the others faint (W at 1e-2 of
        its start), and keeps the better: the list's likelihood is then not
        far below its first term's. W's overall scale trades off
        with a ConstantKernel's: ``hyperparameters_`` reports both. With
        ``normalize_y`` W is learned in the units of the normalised targets
        (centred by the least-squares offset, divided by one RMS scale), so
        that its diagonal gives the outputs' relative scales; without a
        constraint each output is first scaled by its own std, as in
        scikit-learn. Where every point has one frame (no constraint, or
        A constant) and there is one term, G = K (x) U^T W U + noise is factored
        along the eigenvectors of U^T W U: m Choleskys of N x N. Without a
        constraint the outputs are independent (scikit-learn's layouts) only
        where the structure keeps every W diagonal ("shared", "diagonal",
        "independent", fixed diagonal W's): a learned "full" W has the joint
        layouts even where its fit ends diagonal.
    refit_every : int, default=None
        In :meth:`partial_fit`, re-optimise the hyperparameters (from their
        current values, on all the samples so far) once this many samples
        have been added since the last optimisation; ``None`` keeps the
        hyperparameters of the first fit and only updates the factorisation.
        Ignored with ``optimizer=None``.

    Attributes
    ----------
    kernel_ : Kernel
        The scalar kernel with the fitted hyperparameters (of the first term).
    kernels_ : list of Kernel
        The fitted scalar kernel of every term of ``output_covariance``.
    output_covariance_ : ndarray of shape (n_outputs, n_outputs) or (n_terms, n_outputs, n_outputs)
        The fitted W (of every term, for a list), in the units of the
        normalised targets; the identity for ``"shared"``.
    log_marginal_likelihood_value_ : float
        Log marginal likelihood of ``kernel_.theta`` and the learned
        constants (of the normalised targets when ``normalize_y=True``).
    constraint_, metric_ : callable or None
        The constraint and metric of the fitted model: copies holding the
        learned constants where they are
        :class:`~sknhgp.constraints.Parametric`, else the given ones.
    constraint_params_ : dict
        The constants with bounds (not ``"fixed"``), keyed as nested
        parameters (``{"constraint__radius": 1.02, "metric__ratio": 2.9}``):
        learned, or as given when ``optimizer=None``; empty when there are
        none. With ``normalize_y`` the normalisation is computed
        at their initial values and held fixed while they are learned.
    noise_variance_ : float or ndarray of shape (n_outputs,)
        :math:`\sigma^2` of the ``WhiteKernel`` terms of ``kernel_``, in the
        units of y (0 without a WhiteKernel; ``alpha`` comes on top). One per
        output when ``normalize_y`` scales each output (no constraint).
    hyperparameters_ : dict
        The fitted hyperparameters, readable: each free hyperparameter of
        ``kernel_`` by its nested name, in natural units (not logs; relative
        to ``target_scale**2`` for variances when ``normalize_y=True``), the
        ``noise_variance`` in the units of y, the ``target_scale`` and the
        learned constants (as in ``constraint_params_``). With an output
        covariance also the hyperparameters of the other terms' kernels
        (``term_1__...``), ``output_scales`` (each output's prior std before
        the projection, sqrt(k(x, x) W_aa), in the units of y) and
        ``output_correlation`` (W as a correlation matrix), lists for several
        terms.
    X_train_ : ndarray of shape (n_samples, n_features)
        Training inputs.
    y_train_ : ndarray of shape (n_samples,) or (n_samples, n_outputs)
        Training targets, as given.
    n_outputs_ : int
        Dimension n of the vector field.
    L_ : ndarray or None
        Lower Cholesky factor of the reduced Gram matrix (``(N m) x (N m)``),
        or of the ``N x N`` matrix K + noise when the Gram matrix is
        ``K (x) I_m``; None when it is factored direction by direction (an
        output covariance with one frame everywhere).
    alpha_ : ndarray of shape (n_reduced,)
        Dual weights G^-1 z of the reduced targets, sample-major. Without a
        constraint, scikit-learn's (n_samples, n_outputs), or (n_samples,)
        for one output.
    n_features_in_ : int
        Number of features seen during fit.
    feature_names_in_ : ndarray of shape (`n_features_in_`,)
        Names of features seen during fit, when X has string column names.

    See Also
    --------
    sklearn.gaussian_process.GaussianProcessRegressor : the unconstrained GP.

    Examples
    --------
    A unicycle moves only along its heading phi: A(q) = [sin phi, -cos phi, 0].

    >>> import numpy as np
    >>> from sklearn.gaussian_process.kernels import RBF, WhiteKernel
    >>> from sknhgp import NonholonomicGPRegressor
    >>> def no_side_slip(X):
    ...     phi = X[:, 2]
    ...     return np.stack([np.sin(phi), -np.cos(phi), 0 * phi], axis=1)[:, None, :]
    >>> rng = np.random.default_rng(0)
    >>> X = rng.uniform(-2, 2, size=(30, 3))
    >>> y = np.stack([np.cos(X[:, 2]), np.sin(X[:, 2]), 0.3 * X[:, 0]], axis=1)
    >>> y += 0.01 * rng.normal(size=y.shape)
    >>> kernel = 1.0 * RBF([1.0, 1.0, 1.0]) + WhiteKernel(1e-3)
    >>> gp = NonholonomicGPRegressor(kernel, constraint=no_side_slip).fit(X, y)
    >>> bool(0.5 < gp.noise_variance_ / 0.01**2 < 2)  # sigma^2 learned from the noise
    True
    >>> mean, std = gp.predict(X[:5], return_std=True)
    >>> mean.shape, std.shape
    ((5, 3), (5, 3))
    >>> violation = np.einsum("ikj,ij->ik", no_side_slip(X[:5]), mean)
    >>> bool(np.abs(violation).max() < 1e-12)
    True
    """

    def _make_model(self, data, parameters):
        return ExactModel(data, parameters)

    def _add_samples(self, X, y):
        """partial_fit's step: grow the factor by a block Cholesky update."""
        all_or_nothing(self, partial_fit_attributes, self, X, y)
        self.__dict__.pop("L_", None)  # assembled from the grown factor when asked

    def __getattr__(self, name):
        # L_ of a model grown by partial_fit: its factor is kept in blocks (see
        # _factor), assembled here once, on first access
        state = self.__dict__
        if name != "L_" or "_posterior" not in state:
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        L = state["_posterior"].latent.gram.L
        state["L_"] = None if L is None else dense_factor(L)
        return state["L_"]
