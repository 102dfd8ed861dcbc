"""Classical predictors: constant velocity, Kalman filters, Gaussian processes."""

from baselines.constant_velocity import ConstantVelocity

__all__ = ["ConstantVelocity"]
