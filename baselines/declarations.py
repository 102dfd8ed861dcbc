"""The classical predictors, declared as data: name, class, kind and description of each.

:data:`DECLARATIONS` is the object of the entry point ``baselines`` of the
group ``traj_toolkit.predictor_tables`` (``pyproject.toml``): the registry
and ``traj predictors`` read it without importing filterpy, scikit-learn or
the predictors' modules; a predictor's class is imported when one is created.
The other capabilities (``stochastic``, ``cost``) are the classes' own.
"""

from __future__ import annotations

from toolkit.predictors.declaration import PredictorDeclaration

__all__ = ["DECLARATIONS"]


def _declare(name: str, target: str, probabilistic: bool, description: str) -> PredictorDeclaration:
    return PredictorDeclaration(name=name, target=f"baselines.{target}", description=description,
                                probabilistic=probabilistic)


#: The ten classical predictors (the entry point ``baselines`` of ``traj_toolkit.predictor_tables``).
DECLARATIONS: tuple[PredictorDeclaration, ...] = (
    _declare("cv", "constant_velocity:ConstantVelocity", False,
             "Constant velocity: extrapolates the last observed velocity (deterministic)"),
    _declare("cv-sampler", "constant_velocity:CVSampler", True,
             "Constant velocity turned by a random heading (OUR-S); heading spread fitted by maximum likelihood"),
    _declare("kalman-cv", "kalman:KalmanCV", True,
             "Kalman filter, constant velocity (filterpy); noise learned by forecast likelihood"),
    _declare("kalman-imm", "kalman:KalmanIMM", True,
             "IMM of a quiet and a manoeuvring constant-velocity Kalman filter (filterpy); noise learned"),
    _declare("kalman-adaptive", "kalman_adaptive:KalmanAdaptive", True,
             "Kalman filter, constant velocity, process noise growing with the observed speed; learned"),
    _declare("gp-time", "gp:GPTime", True,
             "GP over time per window and axis (RBF + linear + white; hyper-parameters learned once)"),
    _declare("gp-regression", "gp:GPRegression", True,
             "GP regression from the relative observed track to the future displacements (scikit-learn)"),
    _declare("social-force", "social_force:SocialForce", False,
             "Social-force model (Helbing-Molnar) among neighbours walking on; parameters fitted on ADE"),
    _declare("social-force-gauss", "social_force:SocialForceGauss", True,
             "Social-force model with a Gaussian spread per step learned from training residuals"),
    _declare("cv-avoid", "social_force:CVAvoid", False,
             "Constant velocity that turns or slows down to keep clear of neighbours walking on (deterministic)"),
)
