"""Last-layer Laplace approximation of a trained network, with laplace-torch.

The network's weights are the MAP estimate; only its last layer (the linear
``output`` layer) gets a Gaussian posterior, fitted after training without
changing any weight:

1. the penultimate features ``phi(x)`` of the training windows
   (:meth:`bayes.models.TrajectoryNet.features`, dropout off) are computed
   once, so the posterior lives over the last layer's weights and bias;
2. the observation noise of the standardised targets is a covariance of the
   whole path per window, ``(2 pred_len, 2 pred_len)``: for a heteroscedastic
   network block-diagonal with the Gaussian head's own 2x2 prediction per
   step, for a point network the covariance of its residual paths on the
   validation windows (shared by every window; it keeps how errors of
   consecutive steps go together);
3. :class:`laplace.Laplace` (``"regression"``, the generalised Gauss-Newton
   of the Curvlinops backend, ``full`` or ``kron``) is fitted to the last
   layer with its outputs and targets *whitened* by that noise (multiplied
   by the inverse Cholesky factor), so its unit-noise Gaussian likelihood
   is the network's own correlated, heteroscedastic one and the curvature
   is ``sum_n J_n^T Sigma_n^-1 J_n``;
4. the prior precision is optimised by the marginal likelihood
   (``optimize_prior_precision(method="marglik")``);
5. the forecast is the linearised (GLM) predictive of the whole horizon:
   the network's mean, and the joint covariance
   ``J Sigma_post J^T + noise`` over the ``2 pred_len`` outputs
   ``[x_1, y_1, x_2, y_2, ...]``, mapped from standardised units to metres
   (``Sigma_post`` applied by laplace-torch's ``functional_variance``; the
   Jacobians ``J`` taken one window at a time, :meth:`LastLayerLaplace._jacobians`).

Where the steps come from: the LSTM and CNN-LSTM apply one last layer to
every future step, so the posterior of its weights correlates the steps;
the CNN's last layer is dense with its own weights per output, and with
observation noise independent across steps the posterior of those rows is
independent too, so its joint covariance is block-diagonal.

laplace-torch's own ``subset_of_weights="last_layer"`` reads a flat feature
vector into a last layer whose every output is a model output. The LSTM and
CNN-LSTM apply their last layer to each future step, and a Gaussian head's
last layer also predicts the noise, so the last layer is instead given to
:class:`laplace.Laplace` as a model of its own (:class:`LastLayer`, inputs
the features) with ``subset_of_weights="all"``: the same posterior, over
the same weights.

laplace-torch is an optional dependency (the ``laplace`` extra): without it
this module still imports, and :func:`require_laplace` names the package
and the install command.
"""

from __future__ import annotations

import importlib.util
import io
import logging
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.func import functional_call, jacrev, vmap
from torch.utils.data import DataLoader, TensorDataset

from bayes.models import GAUSSIAN_OUTPUTS, TrajectoryNet, gaussian_parameters
from bayes.variants import LAPLACE_PACKAGE  # what a -la predictor needs, declared with the grid
from toolkit._io import atomic_write_bytes
from toolkit.errors import ConfigError
from toolkit.gaussian import symmetrise

__all__ = [
    "LAPLACE_PACKAGE",
    "HESSIAN_STRUCTURES",
    "FULL_HESSIAN_MAX_PARAMS",
    "LastLayer",
    "LastLayerLaplace",
    "require_laplace",
    "residual_covariance",
    "oas_covariance",
    "hessian_structure",
]

log = logging.getLogger(__name__)

#: Hessian structures of the last layer's posterior; ``auto`` picks ``full`` up to
#: :data:`FULL_HESSIAN_MAX_PARAMS` weights, else ``kron``.
HESSIAN_STRUCTURES = ("auto", "full", "kron")
#: Largest last layer given a full (dense) posterior under ``auto`` (the curvature of a full one is built
#: column by column).
FULL_HESSIAN_MAX_PARAMS = 1000
_TORCHVISION_HINT = (" (the torchvision it brought is a CUDA build beside the CPU torch; nothing here uses it:"
                     " pip uninstall torchvision)")
_BATCH = 256
_FILE = "laplace.pt"
#: Marginal-likelihood steps of the prior precision (Adam on its logarithm, laplace-torch's defaults otherwise).
MARGLIK_STEPS = 100


def laplace_available() -> bool:
    """Whether laplace-torch is installed (found, not imported)."""
    return importlib.util.find_spec("laplace") is not None


def require_laplace(name: str) -> Any:
    """The ``laplace`` module (imported on first use: it takes seconds), else a one-line :class:`ConfigError`.

    The message names the package and the install command, or, when it is
    installed but fails to import, the reason.
    """
    if not laplace_available():
        raise ConfigError(f"{name} needs {LAPLACE_PACKAGE['laplace']}")
    try:
        # Imported here, not with this module: the networks' other variants never pay for it.
        import laplace
    except Exception as exc:  # noqa: BLE001 - any failure of the package's import is one line
        reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        hint = _TORCHVISION_HINT if "torchvision" in reason else ""
        raise ConfigError(f"{name}: laplace-torch is installed but fails to import: {reason}{hint}") from None
    return laplace


def hessian_structure(choice: str, n_params: int) -> str:
    """``full`` or ``kron`` for a last layer of ``n_params`` weights (``choice`` one of :data:`HESSIAN_STRUCTURES`)."""
    if choice not in HESSIAN_STRUCTURES:
        raise ConfigError(f"laplace_hessian must be one of {', '.join(HESSIAN_STRUCTURES)}, got {choice!r}")
    if choice != "auto":
        return choice
    return "full" if n_params <= FULL_HESSIAN_MAX_PARAMS else "kron"


class LastLayer(nn.Module):
    """The last layer of a network as a model of its features, whitened by the observation noise.

    Its input packs, per window, the penultimate features and the whitening
    matrix of the path: ``(batch, n_feature_values + (2 pred_len)^2)``; its
    output is the whitened mean path ``W mu``, ``(batch, 2 pred_len)``,
    ``mu`` step-major. With identity whitening it is the network's mean.

    Parameters
    ----------
    net : TrajectoryNet
        The trained network; its ``output`` layer is copied (the network is left alone).
    feature_shape : tuple of int
        Shape of one window's features (without the batch axis).
    """

    def __init__(self, net: TrajectoryNet, feature_shape: tuple[int, ...]):
        super().__init__()
        self.output = nn.Linear(net.output.in_features, net.output.out_features)
        self.output.load_state_dict(net.output.state_dict())
        self.feature_shape = tuple(int(s) for s in feature_shape)
        self.n_feature_values = int(np.prod(self.feature_shape))
        self.pred_len = int(net.pred_len)
        self.n_outputs = int(net.n_outputs)
        self._outputs_of = net.outputs_of

    def pack(self, features: torch.Tensor, whitening: torch.Tensor) -> torch.Tensor:
        """Inputs ``(batch, ...)`` of features ``(batch, *feature_shape)`` and whitening
        ``(batch, 2 pred_len, 2 pred_len)``."""
        return torch.cat([features.reshape(len(features), -1), whitening.reshape(len(whitening), -1)], dim=1)

    def forward(self, packed: torch.Tensor) -> torch.Tensor:
        phi = packed[:, :self.n_feature_values].reshape(-1, *self.feature_shape)
        whitening = packed[:, self.n_feature_values:].reshape(-1, 2 * self.pred_len, 2 * self.pred_len)
        mean = self._outputs_of(self.output(phi))[..., :2].reshape(len(packed), 2 * self.pred_len, 1)
        return (whitening @ mean).squeeze(-1)


def _features(net: TrajectoryNet, x: torch.Tensor) -> torch.Tensor:
    with torch.no_grad():
        if len(x) == 0:
            return net.features(x)
        return torch.cat([net.features(x[s:s + _BATCH]) for s in range(0, len(x), _BATCH)])


def _raw(net: TrajectoryNet, features: torch.Tensor) -> torch.Tensor:
    with torch.no_grad():
        return net.outputs_of(net.output(features))


def _noise(net: TrajectoryNet, raw: torch.Tensor, residual_cov: np.ndarray | None) -> torch.Tensor:
    """Noise covariances of the path ``(batch, 2 pred_len, 2 pred_len)`` (float64), standardised targets."""
    if net.n_outputs == GAUSSIAN_OUTPUTS:
        _, chol = gaussian_parameters(raw)
        steps = (chol @ chol.transpose(-1, -2)).double()  # (batch, pred_len, 2, 2)
        n, h = steps.shape[:2]
        joint = torch.zeros(n, h, 2, h, 2, dtype=torch.float64)
        idx = torch.arange(h)
        joint[:, idx, :, idx, :] = steps.transpose(0, 1)
        return joint.reshape(n, 2 * h, 2 * h)
    return torch.as_tensor(residual_cov, dtype=torch.float64).expand(len(raw), -1, -1)


def residual_covariance(net: TrajectoryNet, x: torch.Tensor, y: torch.Tensor) -> np.ndarray:
    """Covariance ``(2 pred_len, 2 pred_len)`` of a point network's residual paths ``y - net(x)`` (standardised).

    Residuals are about zero mean (the network is fitted with squared
    error), so this is their second moment, shrunk by :func:`oas_covariance`
    (on ZARA1 ``within``, shrinking only the correlations instead gave lower
    coverage and a worse NLL); a small ridge keeps it positive definite.

    Parameters
    ----------
    x : Tensor, shape (n, obs_len, 4)
    y : Tensor, shape (n, pred_len, 2)
    """
    if len(x) < 2:
        raise ConfigError("the observation noise of a Laplace approximation needs at least 2 windows")
    resid = (y.double() - _raw(net, _features(net, x))[..., :2].double()).reshape(len(x), -1).numpy()
    cov = oas_covariance(resid)
    return cov + 1e-6 * max(float(np.trace(cov)) / len(cov), 1e-6) * np.eye(len(cov))


def oas_covariance(x: np.ndarray) -> np.ndarray:
    """The Oracle Approximating Shrinkage estimate of the covariance of zero-mean rows ``x`` ``(n, p)``.

    The sample second moment shrunk towards ``tr(S) / p`` times the identity
    by the closed-form weight of Chen, Wiesel, Eldar and Hero (2010), as
    scikit-learn's ``oas(assume_centered=True)``. A path of 12 steps has 24
    dimensions, and validation windows of a small scene are few: unshrunk,
    its smallest directions are too narrow and whole-path coverage collapses.

    Returns
    -------
    ndarray, shape (p, p)
    """
    n, p = x.shape
    emp = x.T @ x / n
    mu = float(np.trace(emp)) / p
    alpha = float(np.mean(emp**2))
    num = alpha + mu**2
    den = (n + 1.0) * (alpha - mu**2 / p)
    shrinkage = 1.0 if den == 0 else min(num / den, 1.0)
    cov = (1.0 - shrinkage) * emp
    cov.flat[:: p + 1] += shrinkage * mu
    return cov


class LastLayerLaplace:
    """The fitted last-layer Laplace approximation of one network (see the module docstring).

    Parameters
    ----------
    net : TrajectoryNet
        Trained, left unchanged.
    structure : {"full", "kron"}
    residual_cov : ndarray, shape (2 pred_len, 2 pred_len), optional
        Observation noise of a point network (standardised); ignored for a Gaussian head.
    """

    def __init__(self, net: TrajectoryNet, structure: str, residual_cov: np.ndarray | None = None,
                 name: str = "laplace"):
        self.lib = require_laplace(name)
        self.net = net
        self.structure = structure
        self.residual_cov = None if residual_cov is None else np.asarray(residual_cov, dtype=np.float64)
        if net.n_outputs != GAUSSIAN_OUTPUTS and self.residual_cov is None:
            raise ConfigError(f"{name}: a point network needs the covariance of its residuals")
        probe = _features(net, torch.zeros(1, net.obs_len, 4))
        self.head = LastLayer(net, tuple(probe.shape[1:]))
        self.la = self.lib.Laplace(self.head, "regression", subset_of_weights="all", hessian_structure=structure)

    @property
    def n_params(self) -> int:
        """Weights of the last layer (the posterior's dimension)."""
        return sum(p.numel() for p in self.head.parameters())

    def _whitened(self, x: torch.Tensor, y: torch.Tensor | None):
        features = _features(self.net, x)
        noise = _noise(self.net, _raw(self.net, features), self.residual_cov)
        chol = torch.linalg.cholesky(noise)
        eye = torch.eye(chol.shape[-1], dtype=torch.float64).expand_as(chol)
        whitening = torch.linalg.solve_triangular(chol, eye, upper=False)
        packed = self.head.pack(features, whitening.float())
        if y is None:
            return packed
        target = (whitening @ y.double().reshape(len(y), -1, 1)).squeeze(-1)
        return packed, target.float()

    def fit(self, x: torch.Tensor, y: torch.Tensor) -> LastLayerLaplace:
        """Fit to training inputs ``(n, obs_len, 4)`` and targets ``(n, pred_len, 2)``, then the prior precision."""
        packed, target = self._whitened(x, y)
        loader = DataLoader(TensorDataset(packed, target), batch_size=_BATCH)
        self.la.fit(loader)
        self.la.optimize_prior_precision(method="marglik", pred_type="glm", n_steps=MARGLIK_STEPS)
        return self

    def predict(self, x: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
        """Mean ``(n, pred_len, 2)`` and joint covariance ``(n, 2 pred_len, 2 pred_len)``, standardised units.

        The covariance is the epistemic one of the GLM predictive plus the
        observation noise.
        """
        n, h = len(x), self.net.pred_len
        if n == 0:
            return np.zeros((0, h, 2)), np.zeros((0, 2 * h, 2 * h))
        features = _features(self.net, x)
        raw = _raw(self.net, features)
        noise = _noise(self.net, raw, self.residual_cov).numpy()
        dense = self._kron_dense_variance(features)  # every window at once, when the closed form applies
        if dense is not None:
            joint = dense.double().numpy()
        else:
            identity = torch.eye(2 * h).expand(n, 2 * h, 2 * h)
            joint = np.concatenate([
                self.la.functional_variance(self._jacobians(self.head.pack(features[s:s + _BATCH],
                                                                           identity[s:s + _BATCH]))).double().numpy()
                for s in range(0, n, _BATCH)
            ])
        joint = symmetrise(joint) + noise
        return raw[..., :2].double().numpy(), joint

    def _jacobians(self, packed: torch.Tensor) -> torch.Tensor:
        """Jacobians ``(batch, 2 pred_len, n_params)`` of the last layer's outputs, one window at a time.

        What laplace-torch's GLM predictive uses, in the order of its parameter
        vector; its own ``jacrev`` over a whole batch differentiates every output
        of the batch with respect to every window (about the batch size times
        the work), this ``vmap`` of a per-window ``jacrev`` gives the same numbers.
        """
        params = {name: p.detach() for name, p in self.head.named_parameters()}

        def outputs(p: dict, row: torch.Tensor) -> torch.Tensor:
            return functional_call(self.head, p, (row.unsqueeze(0),)).squeeze(0)

        with torch.no_grad():
            jac = vmap(jacrev(outputs), in_dims=(None, 0))(params, packed)
        return torch.cat([jac[name].reshape(len(packed), -1, params[name].numel()) for name in params], dim=2)

    def _kron_dense_variance(self, features: torch.Tensor) -> torch.Tensor | None:
        """``J Sigma_post J^T`` ``(batch, 2 pred_len, 2 pred_len)`` of a dense last layer under a Kronecker posterior.

        For a last layer reading one flat feature vector ``phi`` per window
        (the CNN's), output ``o`` is row ``j(o)`` of ``W phi + b``, so its
        Jacobian is ``e_j (x) phi`` for the weights and ``e_j`` for the bias.
        With laplace-torch's eigendecomposed factors (weights ``Q1, l1`` over
        the rows and ``Q2, l2`` over the inputs, prior ``delta``; bias ``Qb, lb``)
        the covariance of outputs ``o, o'`` is
        ``sum_a Q1[j, a] Q1[j', a] sum_b (Q2^T phi)_b^2 / (l1_a l2_b + delta)``
        plus ``sum_a Qb[j, a] Qb[j', a] / (lb_a + delta_b)``: the
        ``functional_variance`` of laplace-torch for these Jacobians without
        forming them. ``None`` where the layout is another (per-step
        features, damping, another grouping): the caller takes the general way.
        """
        posterior = self.la.posterior_precision
        if features.dim() != 2 or not hasattr(posterior, "eigenvectors") or getattr(posterior, "damping", True):
            return None
        groups = list(zip(posterior.eigenvectors, posterior.eigenvalues, posterior.deltas))
        if len(groups) != 2 or len(groups[0][0]) != 2 or len(groups[1][0]) != 1:
            return None
        (q1, q2), (l1, l2), delta_w = groups[0]
        (qb,), (lb,), delta_b = groups[1]
        if q1.shape[0] != self.head.output.out_features or q2.shape[0] != features.shape[1]:
            return None
        rows = self._mean_rows()
        psi = features.to(q2.dtype) @ q2  # (batch, inputs): Q2^T phi
        weight_scale = (psi * psi) @ (1.0 / (torch.outer(l1, l2) + delta_w)).T  # (batch, rows)
        q = q1[rows]  # (2 pred_len, rows)
        var_w = torch.einsum("oa,na,pa->nop", q, weight_scale, q)
        qb_rows = qb[rows]
        var_b = (qb_rows / (lb + delta_b)) @ qb_rows.T
        return var_w + var_b

    def _mean_rows(self) -> torch.Tensor:
        """The last layer's output row behind each of the ``2 pred_len`` mean outputs ``[x_1, y_1, ...]``."""
        probe = torch.arange(self.head.output.out_features, dtype=torch.float64).unsqueeze(0)
        return self.head._outputs_of(probe)[..., :2].reshape(-1).long()

    # ----------------------------------------------------------- persistence
    def save(self, directory: Path) -> dict[str, Any]:
        """Write laplace-torch's state (mean, curvature, prior precision) to ``laplace.pt``; return the rest."""
        buf = io.BytesIO()
        torch.save(self.la.state_dict(), buf)
        atomic_write_bytes(directory / _FILE, buf.getvalue())
        return {
            "structure": self.structure,
            "residual_cov": None if self.residual_cov is None else self.residual_cov.tolist(),
            "prior_precision": self.prior_precision(),
        }

    @classmethod
    def load(cls, net: TrajectoryNet, directory: Path, state: dict[str, Any], name: str) -> LastLayerLaplace:
        """Rebuild what :meth:`save` wrote for the same network."""
        obj = cls(net, str(state["structure"]), state.get("residual_cov"), name=name)
        obj.la.load_state_dict(torch.load(directory / _FILE, map_location="cpu", weights_only=True))
        return obj

    def prior_precision(self) -> float:
        """The optimised (scalar) prior precision."""
        return float(torch.as_tensor(self.la.prior_precision).reshape(-1)[0])
