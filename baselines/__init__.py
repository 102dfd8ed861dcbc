"""Classical predictors: constant velocity, Kalman filters, Gaussian processes, social force and avoidance."""

from baselines.constant_velocity import ConstantVelocity
from baselines.gp import GPRegression, GPTime
from baselines.kalman import KalmanCV, KalmanIMM
from baselines.kalman_adaptive import KalmanAdaptive
from baselines.social_force import CVAvoid, SocialForce, SocialForceGauss

__all__ = [
    "ConstantVelocity", "KalmanCV", "KalmanIMM", "KalmanAdaptive", "GPTime", "GPRegression",
    "SocialForce", "SocialForceGauss", "CVAvoid",
]
