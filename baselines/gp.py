"""Gaussian-process forecasters (scikit-learn).

``gp-time``
    Per window, a GP over time for x and one for y, fitted to the observed
    steps and extrapolated over the horizon. The kernel's hyper-parameters are
    learned once, by marginal likelihood over a sample of whole training
    windows (observed and future steps),
    and then held fixed: since every window is observed at the same times,
    the predictive weights and covariance are one small closed-form solve
    shared by all windows.
``gp-regression``
    A learned map from the observed trajectory relative to its last position
    to the future displacements: one :class:`~sklearn.gaussian_process.GaussianProcessRegressor`
    with a shared kernel for all ``2 * pred_len`` outputs, trained on a
    seeded subset of the training windows.

Speed units (``speed_norm=True``, off by default)
    Both can learn and forecast in units of each window's speed scale, its
    mean observed step length floored at :data:`toolkit.speed.SPEED_FLOOR`
    (:func:`toolkit.speed.speed_scale`): ``gp-regression`` divides its inputs
    and outputs (positions relative to the last observation) by it,
    ``gp-time`` its centred series when learning the kernel; the forecast's
    means are mapped back by the scale and its covariances by its square, so
    walkers twice as fast get twice the offsets and four times the
    covariances. For a given kernel ``gp-time``'s means are linear in the
    observed positions: the option changes them only through the kernel it
    learns in those units, and scales its spreads.

Both forecast future *measurements*: the learned white-noise level is part
of each step's variance. Covariances are diagonal per step and cleaned to
symmetric positive definite.

Joint covariance over the horizon
---------------------------------
``gp-time``: the GP posterior is a joint Gaussian over the future times,
``Sigma = K(t*, t*) - K(t*, t) K(t, t)^-1 K(t, t*)`` (``horizon x horizon``,
white noise on its diagonal only, since measurement noise is independent
between steps), the same for x and y, which are independent GPs: the joint
over the path is ``Sigma`` for each axis and zero between axes.

``gp-regression``: scikit-learn models the ``2 pred_len`` outputs as
independent GPs sharing one kernel on normalised outputs, so under the model
as fitted the joint is diagonal (no correlation between steps, which is what
per-step sampling assumes). With ``step_correlation="coregional"`` (the
default) the outputs of each axis are instead read as one intrinsic
coregionalisation model, ``Cov(f_a(x), f_b(x')) = B_ab k(x, x')``, whose
posterior mean is the same as the independent one and whose posterior
covariance at a test input is ``B_ab sigma^2(x*)`` for the shared normalised
variance ``sigma^2(x*)``. ``B`` is the maximum-likelihood estimate given the
kernel, ``Y^T K^-1 Y / n`` on the normalised training outputs, rescaled to a
correlation matrix so that every per-step variance stays exactly that of
the independent model. Outputs of different axes stay uncorrelated (the per-step
covariances stay diagonal, as before). ``step_correlation="independent"``
gives the diagonal joint.
"""

from __future__ import annotations

import logging
import math
import warnings
from typing import Any

import numpy as np
from scipy.linalg import cho_factor, cho_solve
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import (
    RBF,
    ConstantKernel,
    DotProduct,
    Kernel,
    WhiteKernel,
)

from toolkit.errors import ConfigError
from toolkit.forecast import Forecast
from toolkit.gaussian import correlation_matrix, diagonal_covariance, symmetrise
from toolkit.predictors.base import BasePredictor
from toolkit.speed import speed_scale
from toolkit.windows import Windows

__all__ = ["GPTime", "GPRegression", "time_kernel", "regression_kernel", "kernel_hyperparameters",
           "shared_kernel_lml", "fit_shared_kernel", "gp_time_weights", "gp_time_joint", "axis_joint",
           "coregional_correlation"]

log = logging.getLogger(__name__)

#: Jitter (m^2, or normalised units for gp-regression) added to kernel diagonals.
JITTER = 1e-10


def time_kernel() -> Kernel:
    """Initial kernel of ``gp-time`` over time in seconds.

    ``C * RBF(length_scale) + C * DotProduct(sigma_0) + WhiteKernel``: smooth
    deviations, a linear trend (constant velocity) and white measurement noise.
    """
    return (
        ConstantKernel(0.1, (1e-6, 1e3)) * RBF(2.0, (0.05, 1e3))
        + ConstantKernel(1.0, (1e-4, 1e3)) * DotProduct(1.0, (1e-4, 1e3))
        + WhiteKernel(1e-3, (1e-8, 10.0))
    )


def regression_kernel() -> Kernel:
    """Initial kernel of ``gp-regression`` over relative observed positions (m).

    ``C * RBF(length_scale) + C * DotProduct(sigma_0) + WhiteKernel``, on
    normalised outputs; the linear part contains constant-velocity extrapolation.
    """
    return (
        ConstantKernel(0.1, (1e-6, 1e3)) * RBF(3.0, (0.05, 1e3))
        + ConstantKernel(0.1, (1e-6, 1e3)) * DotProduct(1.0, (1e-4, 1e3))
        + WhiteKernel(0.1, (1e-8, 10.0))
    )


def kernel_hyperparameters(kernel: Kernel) -> dict[str, float]:
    """The kernel's hyper-parameters by name (e.g. ``k1__k1__k2__length_scale``), JSON-able."""
    names = [h.name for h in kernel.hyperparameters if not h.fixed]
    return {name: float(v) for name, v in zip(names, np.exp(kernel.theta))}


def _readable(hyper: dict[str, float]) -> dict[str, float]:
    """Short names for the hyper-parameters of :func:`time_kernel` / :func:`regression_kernel`."""
    rename = {
        "k1__k1__k1__constant_value": "rbf_variance",
        "k1__k1__k2__length_scale": "rbf_length_scale",
        "k1__k2__k1__constant_value": "linear_variance",
        "k1__k2__k2__sigma_0": "linear_sigma_0",
        "k2__noise_level": "noise_level",
    }
    return {rename.get(k, k): v for k, v in hyper.items()}


def shared_kernel_lml(
    kernel: Kernel, theta: np.ndarray, X: np.ndarray, Y: np.ndarray, alpha: float = JITTER
) -> tuple[float, np.ndarray]:
    """Log marginal likelihood of ``m`` outputs sharing one GP kernel, and its gradient.

    The same quantity as scikit-learn's
    ``GaussianProcessRegressor.log_marginal_likelihood`` for multi-output
    targets (the sum over outputs), with the gradient formed from the
    ``(n, n)`` matrix ``A A^T - m K^-1`` instead of an ``(n, n, m)`` array,
    so that it costs ``O(n^2 (m + p))`` on top of the Cholesky factor.

    Parameters
    ----------
    kernel : sklearn Kernel
    theta : ndarray, shape (p,)
        Log hyper-parameters.
    X : ndarray, shape (n, d)
    Y : ndarray, shape (n, m)
        Targets, already normalised.
    alpha : float
        Jitter on the diagonal.

    Returns
    -------
    lml : float
        ``-inf`` when the kernel matrix is not positive definite.
    grad : ndarray, shape (p,)
        With respect to ``theta``.
    """
    k = kernel.clone_with_theta(theta)
    K, K_grad = k(X, eval_gradient=True)
    K[np.diag_indices_from(K)] += alpha
    try:
        factor = cho_factor(K, lower=True, check_finite=False)
    except np.linalg.LinAlgError:
        return -np.inf, np.zeros_like(theta)
    n, m = Y.shape
    A = cho_solve(factor, Y, check_finite=False)
    lml = (-0.5 * float(np.sum(Y * A)) - m * float(np.log(np.diag(factor[0])).sum())
           - 0.5 * n * m * math.log(2 * math.pi))
    K_inv = cho_solve(factor, np.eye(n), check_finite=False)
    inner = A @ A.T - m * K_inv
    grad = 0.5 * np.einsum("ij,ijp->p", inner, K_grad)
    return lml, grad


def fit_shared_kernel(
    kernel: Kernel, X: np.ndarray, Y: np.ndarray, *, max_iter: int = 200, alpha: float = JITTER
) -> tuple[Kernel, float]:
    """Maximise :func:`shared_kernel_lml` over the kernel's log hyper-parameters (L-BFGS-B, within bounds).

    Parameters
    ----------
    kernel : sklearn Kernel
        Start point and bounds.
    X : ndarray, shape (n, d)
    Y : ndarray, shape (n, m)
        Normalised targets.

    Returns
    -------
    kernel : sklearn Kernel
        With the fitted hyper-parameters.
    lml : float
        Its log marginal likelihood.
    """
    from scipy.optimize import minimize

    def negative(theta: np.ndarray) -> tuple[float, np.ndarray]:
        lml, grad = shared_kernel_lml(kernel, theta, X, Y, alpha)
        if not np.isfinite(lml):
            return 1e25, np.zeros_like(theta)
        return -lml, -grad

    result = minimize(negative, kernel.theta, jac=True, method="L-BFGS-B", bounds=kernel.bounds,
                      options={"maxiter": int(max_iter)})
    return kernel.clone_with_theta(result.x), -float(result.fun)


def _subsample_order(n: int, seed: int) -> np.ndarray:
    """A seeded permutation of ``range(n)``; its prefixes are nested subsamples."""
    return np.random.default_rng(seed).permutation(n)


def axis_joint(corr_x: np.ndarray, corr_y: np.ndarray, step_cov: np.ndarray) -> np.ndarray:
    """Step-major joint covariance with uncorrelated axes from per-axis correlations across steps.

    Parameters
    ----------
    corr_x, corr_y : ndarray, shape (horizon, horizon) or (n, horizon, horizon)
        Correlation of each axis between steps (unit diagonal).
    step_cov : ndarray, shape (n, horizon, 2, 2)
        Per-step covariances with zero off-diagonal; their standard deviations
        scale the correlations and their blocks are kept exactly.

    Returns
    -------
    ndarray, shape (n, 2 horizon, 2 horizon)
    """
    n, horizon = step_cov.shape[:2]
    joint = np.zeros((n, horizon, 2, horizon, 2))
    for a, corr in enumerate((corr_x, corr_y)):
        sd = np.sqrt(step_cov[..., a, a])
        joint[:, :, a, :, a] = corr * sd[:, :, None] * sd[:, None, :]
    steps = np.arange(horizon)
    joint[:, steps, :, steps, :] = np.swapaxes(step_cov, 0, 1)
    return joint.reshape(n, 2 * horizon, 2 * horizon)



# ----------------------------------------------------------------- gp-time
def _obs_times(obs_len: int, dt: float) -> np.ndarray:
    """Observed times ``(obs_len, 1)`` in seconds, centred on the middle of the observation."""
    return ((np.arange(obs_len) - (obs_len - 1) / 2.0) * dt)[:, None]


def _future_times(obs_len: int, horizon: int, dt: float) -> np.ndarray:
    """Future times ``(horizon, 1)`` on the axis of :func:`_obs_times`."""
    return ((obs_len - 1) / 2.0 * dt + np.arange(1, horizon + 1) * dt)[:, None]


def gp_time_weights(kernel: Kernel, obs_len: int, horizon: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form predictive weights and variances of a GP over time, shared by all windows.

    Parameters
    ----------
    kernel : sklearn Kernel
        With fixed hyper-parameters; its white-noise term enters the observed
        and the future variances.
    obs_len, horizon : int
    dt : float

    Returns
    -------
    weights : ndarray, shape (horizon, obs_len)
        Predictive mean of step ``k`` is ``weights[k] @ y_obs`` (centred data).
    variance : ndarray, shape (horizon,)
        Predictive variance of a future measurement.
    """
    t_obs = _obs_times(obs_len, dt)
    t_fut = _future_times(obs_len, horizon, dt)
    K = kernel(t_obs) + JITTER * np.eye(obs_len)
    K_star = kernel(t_fut, t_obs)
    factor = cho_factor(K, lower=True)
    weights = cho_solve(factor, K_star.T).T
    variance = kernel.diag(t_fut) - np.einsum("ht,ht->h", weights, K_star)
    return weights, np.clip(variance, JITTER, None)


def gp_time_joint(kernel: Kernel, obs_len: int, horizon: int, dt: float) -> np.ndarray:
    """Posterior covariance of a GP over time between the future steps, shared by all windows.

    ``K(t*, t*) - K(t*, t) K(t, t)^-1 K(t, t*)``; its diagonal is (before
    clipping) the variance of :func:`gp_time_weights`.

    Returns
    -------
    ndarray, shape (horizon, horizon)
        Of a future measurement of one axis.
    """
    t_obs = _obs_times(obs_len, dt)
    t_fut = _future_times(obs_len, horizon, dt)
    K = kernel(t_obs) + JITTER * np.eye(obs_len)
    K_star = kernel(t_fut, t_obs)
    factor = cho_factor(K, lower=True)
    posterior = kernel(t_fut) - K_star @ cho_solve(factor, K_star.T)
    return symmetrise(posterior)


class GPTime(BasePredictor):
    """A Gaussian process over time for x and y of each window, extrapolated over the horizon.

    Each window's observed positions, centred on their mean per axis, are
    treated as noisy samples of a GP over time (seconds, centred on the
    middle of the observation) with kernel
    ``C * RBF + C * DotProduct + WhiteKernel``. The hyper-parameters are
    shared by all windows and both axes and learned once, by maximising the
    summed log marginal likelihood of ``n_hyper_windows`` seeded training
    windows (scikit-learn's optimiser; see ``hyper_data`` for which steps). Prediction is then a closed-form
    solve with one ``(obs_len, obs_len)`` Cholesky factor for all windows.

    Parameters
    ----------
    n_hyper_windows : int
        Training windows whose marginal likelihood sets the hyper-parameters.
    hyper_data : {"window", "observed"}
        Series whose marginal likelihood is maximised: ``"window"``, the whole
        training windows (observed and future steps, on the prediction's time
        axis and centring), so that the kernel describes motion over the
        forecast horizon; ``"observed"``, the observed steps only (the
        kernel then only has to explain 3.2 s of track, and extrapolates
        over-confidently).
    n_restarts : int
        Extra optimiser starts (seeded) of scikit-learn.
    seed : int
    speed_norm : bool
        Learn the kernel on series in units of each window's speed scale and
        multiply the forecast's covariances by its square (see the module
        docstring; default False).
    """

    probabilistic = True
    cost = "medium"
    quick_params: dict[str, Any] = {"n_hyper_windows": 300}
    tiny_params: dict[str, Any] = {"n_hyper_windows": 60}

    def __init__(self, n_hyper_windows: int = 1000, hyper_data: str = "window", n_restarts: int = 0, seed: int = 0,
                 speed_norm: bool = False):
        self.n_hyper_windows = n_hyper_windows
        self.hyper_data = hyper_data
        self.n_restarts = n_restarts
        self.seed = seed
        self.speed_norm = speed_norm

    def _fit(self, train: Windows, val: Windows | None) -> None:
        if int(self.n_hyper_windows) < 1:
            raise ConfigError(f"{self.name}: n_hyper_windows must be >= 1, got {self.n_hyper_windows!r}")
        if self.hyper_data not in ("window", "observed"):
            raise ConfigError(f"{self.name}: hyper_data must be 'window' or 'observed', got {self.hyper_data!r}")
        idx = np.sort(_subsample_order(len(train), int(self.seed))[: int(self.n_hyper_windows)])
        obs = train.obs[idx]
        centre = obs.mean(axis=1)
        times = _obs_times(train.obs_len, train.dt)
        series = obs
        if self.hyper_data == "window":
            times = np.vstack([times, _future_times(train.obs_len, train.pred_len, train.dt)])
            series = np.concatenate([obs, train.future[idx]], axis=1)
        centred = series - centre[:, None]
        if self.speed_norm:
            centred = centred / speed_scale(obs, train.dt)[:, None, None]
        targets = centred.transpose(1, 0, 2).reshape(series.shape[1], -1)
        gpr = GaussianProcessRegressor(
            kernel=time_kernel(), alpha=JITTER, normalize_y=False,
            n_restarts_optimizer=int(self.n_restarts), random_state=int(self.seed),
        )
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", ConvergenceWarning)
            gpr.fit(times, targets)
        for w in caught:  # e.g. the intercept scale at its lower bound: centred data need none
            log.debug("%s: %s", self.name, w.message)
        self.kernel_theta_ = np.asarray(gpr.kernel_.theta, dtype=np.float64)
        self.log_marginal_likelihood_ = float(gpr.log_marginal_likelihood_value_) / targets.shape[1]
        self._kernel = time_kernel().clone_with_theta(self.kernel_theta_)
        log.info("%s: learned kernel %s", self.name, self._kernel)

    def _set_state(self, state: dict[str, Any]) -> None:
        super()._set_state(state)
        if "kernel_theta_" in state:
            self.kernel_theta_ = np.asarray(state["kernel_theta_"], dtype=np.float64)
            self._kernel = time_kernel().clone_with_theta(self.kernel_theta_)

    def describe_fit(self) -> dict[str, Any]:
        """Learned kernel hyper-parameters and the per-series log marginal likelihood."""
        if not getattr(self, "fitted_", False):
            return {}
        out: dict[str, Any] = _readable(kernel_hyperparameters(self._kernel))
        out["log_marginal_likelihood_per_series"] = float(self.log_marginal_likelihood_)
        return out

    def _predict(self, obs: Windows, horizon: int, seed: int) -> Forecast:
        weights, variance = gp_time_weights(self._kernel, obs.obs_len, horizon, float(obs.dt))
        centre = obs.obs.mean(axis=1)
        mean = centre[:, None] + np.einsum("ht,nta->nha", weights, obs.obs - centre[:, None])
        cov = diagonal_covariance(variance, variance)
        cov = np.broadcast_to(cov, (len(obs),) + cov.shape).copy()
        if self.speed_norm:  # the kernel's variances are of series in speed units
            cov *= (speed_scale(obs.obs, obs.dt) ** 2)[:, None, None, None]
        corr = correlation_matrix(gp_time_joint(self._kernel, obs.obs_len, horizon, float(obs.dt)))
        return Forecast(mean=mean, cov=cov, joint_cov=axis_joint(corr, corr, cov))


# ----------------------------------------------------------- gp-regression
#: Accepted ``step_correlation`` of :class:`GPRegression`.
STEP_CORRELATIONS = ("coregional", "independent")


def coregional_correlation(gpr: GaussianProcessRegressor, pred_len: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-axis correlation between the future steps of a fitted multi-output GP (coregionalisation).

    The maximum-likelihood coregionalisation matrix given the kernel,
    ``B = Y^T K^-1 Y / n`` over the normalised training outputs ``Y``
    (``gpr.alpha_ = K^-1 Y``; round-off eigenvalues below ``1e-12`` of the
    largest are raised to it), split by axis and rescaled to correlations.

    Parameters
    ----------
    gpr : GaussianProcessRegressor
        Fitted with ``normalize_y=True`` on outputs ordered ``[dx_1, dy_1, dx_2, ...]``.
    pred_len : int

    Returns
    -------
    corr_x, corr_y : ndarray, shape (pred_len, pred_len)
    """
    y = (np.asarray(gpr.y_train_) - gpr._y_train_mean) / gpr._y_train_std
    B = y.T @ np.asarray(gpr.alpha_) / y.shape[0]
    eigval, eigvec = np.linalg.eigh(symmetrise(B))  # PSD in exact arithmetic; K^-1 is ill-conditioned
    B = (eigvec * np.clip(eigval, 1e-12 * max(eigval.max(), 1e-300), None)) @ eigvec.T
    return correlation_matrix(B[0::2, 0::2]), correlation_matrix(B[1::2, 1::2])


def _relative_inputs(obs: np.ndarray) -> np.ndarray:
    """Observed positions relative to the last one, without it: ``(n, 2 (obs_len - 1))``."""
    rel = obs[:, :-1] - obs[:, -1:]
    return rel.reshape(obs.shape[0], -1)


class GPRegression(BasePredictor):
    """GP regression of future displacements on the position-normalised observed trajectory.

    Inputs are the observed positions minus the last observed one
    (``2 (obs_len - 1)`` numbers), outputs the future positions minus it
    (``2 pred_len`` numbers, normalised per output). One
    :class:`~sklearn.gaussian_process.GaussianProcessRegressor` with the
    shared kernel ``C * RBF + C * DotProduct + WhiteKernel`` maps one to the
    other and gives a per-output standard deviation.

    Training cost is cubic in the number of windows, so two seeded, nested
    subsets of the training windows are used: the first ``n_hyper_windows``
    (default 500) learn the hyper-parameters by marginal likelihood (summed
    over outputs, :func:`fit_shared_kernel`), then the
    first ``n_train_windows`` (default 1000) form the regression with those
    hyper-parameters held fixed. With the defaults the fit takes a few
    seconds on one core (1500 training windows gave the same UNIV ADE to
    1 cm at twice the prediction time), and prediction costs
    ``O(n_train_windows^2)`` per window, done in batches of ``batch_size``.

    Parameters
    ----------
    n_train_windows : int
    n_hyper_windows : int
    max_iter : int
        Iterations of L-BFGS-B on the marginal likelihood (:func:`fit_shared_kernel`).
    batch_size : int
        Test windows per prediction batch (memory ``batch_size * n_train_windows``).
    seed : int
    step_correlation : {"coregional", "independent"}
        Joint covariance between steps: the per-axis coregionalisation
        estimate or none (see the module docstring); per-step covariances are
        the same either way.
    speed_norm : bool
        Inputs and outputs in units of each window's speed scale (its mean
        observed step length, floored at :data:`toolkit.speed.SPEED_FLOOR`);
        the forecast's means are multiplied back by the scale, its
        covariances by its square (default False).
    """

    probabilistic = True
    cost = "medium"
    quick_params: dict[str, Any] = {"n_train_windows": 800, "n_hyper_windows": 300}
    tiny_params: dict[str, Any] = {"n_train_windows": 150, "n_hyper_windows": 100}

    def __init__(
        self,
        n_train_windows: int = 1000,
        n_hyper_windows: int = 500,
        max_iter: int = 100,
        batch_size: int = 4096,
        seed: int = 0,
        step_correlation: str = "coregional",
        speed_norm: bool = False,
    ):
        self.n_train_windows = n_train_windows
        self.n_hyper_windows = n_hyper_windows
        self.max_iter = max_iter
        self.batch_size = batch_size
        self.seed = seed
        self.step_correlation = step_correlation
        self.speed_norm = speed_norm

    def _fit(self, train: Windows, val: Windows | None) -> None:
        for what in ("n_train_windows", "n_hyper_windows", "batch_size"):
            if int(getattr(self, what)) < 1:
                raise ConfigError(f"{self.name}: {what} must be >= 1, got {getattr(self, what)!r}")
        if self.step_correlation not in STEP_CORRELATIONS:
            raise ConfigError(
                f"{self.name}: step_correlation must be one of {', '.join(STEP_CORRELATIONS)}, "
                f"got {self.step_correlation!r}"
            )
        order = _subsample_order(len(train), int(self.seed))
        hyper_idx = np.sort(order[: min(int(self.n_hyper_windows), int(self.n_train_windows))])
        train_idx = np.sort(order[: int(self.n_train_windows)])
        inputs = _relative_inputs(train.obs)
        outputs = (train.future - train.obs[:, -1:]).reshape(len(train), -1)
        if self.speed_norm:
            scale = speed_scale(train.obs, train.dt)[:, None]
            inputs, outputs = inputs / scale, outputs / scale
        y = outputs[hyper_idx]
        y = (y - y.mean(axis=0)) / np.where(y.std(axis=0) > 0, y.std(axis=0), 1.0)  # as normalize_y
        kernel, lml = fit_shared_kernel(regression_kernel(), inputs[hyper_idx], y, max_iter=int(self.max_iter))
        self.kernel_theta_ = np.asarray(kernel.theta, dtype=np.float64)
        self.log_marginal_likelihood_ = lml / outputs.shape[1]
        self.train_inputs_ = np.ascontiguousarray(inputs[train_idx])
        self.train_outputs_ = np.ascontiguousarray(outputs[train_idx])
        self.obs_len_ = int(train.obs_len)
        self.pred_len_ = int(train.pred_len)
        self.dt_ = float(train.dt)
        self._build()
        log.info("%s: learned kernel %s on %d windows, regression on %d", self.name, self._gpr.kernel_,
                 len(hyper_idx), len(train_idx))

    def _build(self) -> None:
        """The regressor with the learned, fixed kernel, on the stored training subset."""
        kernel = regression_kernel().clone_with_theta(np.asarray(self.kernel_theta_, dtype=np.float64))
        self._gpr = GaussianProcessRegressor(kernel=kernel, alpha=JITTER, normalize_y=True, optimizer=None)
        self._gpr.fit(self.train_inputs_, self.train_outputs_)
        self._step_corr = coregional_correlation(self._gpr, self.pred_len_)

    def _set_state(self, state: dict[str, Any]) -> None:
        super()._set_state(state)
        if "kernel_theta_" in state:
            self.obs_len_, self.pred_len_ = int(self.obs_len_), int(self.pred_len_)
            self._build()

    def describe_fit(self) -> dict[str, Any]:
        """Learned kernel hyper-parameters, subset sizes, per-output log marginal likelihood."""
        if not getattr(self, "fitted_", False):
            return {}
        out: dict[str, Any] = _readable(kernel_hyperparameters(self._gpr.kernel_))
        out["n_train_windows"] = int(self.train_inputs_.shape[0])
        out["log_marginal_likelihood_per_output"] = float(self.log_marginal_likelihood_)
        return out

    def _predict(self, obs: Windows, horizon: int, seed: int) -> Forecast:
        if horizon > self.pred_len_:
            raise ConfigError(
                f"{self.name}: trained for {self.pred_len_} future steps, cannot forecast horizon {horizon}; "
                f"refit on windows with pred_len >= {horizon}"
            )
        if obs.obs_len != self.obs_len_:
            raise ConfigError(f"{self.name}: trained on obs_len {self.obs_len_}, "
                              f"got windows with obs_len {obs.obs_len}")
        if not math.isclose(float(obs.dt), self.dt_, rel_tol=1e-6):
            raise ConfigError(f"{self.name}: trained at dt={self.dt_} s, got windows at dt={obs.dt} s")
        n = len(obs)
        inputs = _relative_inputs(obs.obs)
        scale = speed_scale(obs.obs, obs.dt) if self.speed_norm else np.ones(n)
        inputs = inputs / scale[:, None]
        mean = np.empty((n, self.pred_len_ * 2))
        std = np.empty((n, self.pred_len_ * 2))
        step = int(self.batch_size)
        for start in range(0, n, step):
            m, s = self._gpr.predict(inputs[start:start + step], return_std=True)
            mean[start:start + step] = m.reshape(-1, self.pred_len_ * 2)
            std[start:start + step] = s.reshape(-1, self.pred_len_ * 2)
        mean = mean.reshape(n, self.pred_len_, 2)[:, :horizon] * scale[:, None, None] + obs.obs[:, -1:]
        var = np.clip(std.reshape(n, self.pred_len_, 2)[:, :horizon] ** 2, JITTER, None) * scale[:, None, None] ** 2
        cov = diagonal_covariance(var[..., 0], var[..., 1])
        if self.step_correlation == "independent":
            corr_x = corr_y = np.eye(horizon)
        else:
            corr_x, corr_y = (c[:horizon, :horizon] for c in self._step_corr)
        return Forecast(mean=mean, cov=cov, joint_cov=axis_joint(corr_x, corr_y, cov))
