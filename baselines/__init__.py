"""Classical predictors: constant velocity, Kalman filters, Gaussian processes."""

from baselines.constant_velocity import ConstantVelocity
from baselines.gp import GPRegression, GPTime
from baselines.kalman import KalmanCV, KalmanIMM

__all__ = ["ConstantVelocity", "KalmanCV", "KalmanIMM", "GPTime", "GPRegression"]
