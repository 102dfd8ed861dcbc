"""Classical predictors: constant velocity, Kalman filters, Gaussian processes."""

from baselines.constant_velocity import ConstantVelocity
from baselines.gp import GPRegression, GPTime
from baselines.kalman import KalmanCV, KalmanIMM
from baselines.kalman_adaptive import KalmanAdaptive

__all__ = ["ConstantVelocity", "KalmanCV", "KalmanIMM", "KalmanAdaptive", "GPTime", "GPRegression"]
