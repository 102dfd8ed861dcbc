"""Classical predictors: constant velocity, Kalman filters, Gaussian processes, social force and avoidance.

Registered by their declarations (:mod:`baselines.declarations`), read without
importing the predictors' modules; importing this package imports none of them
either: its classes (``baselines.KalmanCV``, ...) are imported when first asked for.
"""

import importlib

#: Each class and the module that holds it.
_HOMES = {
    "ConstantVelocity": "baselines.constant_velocity",
    "KalmanCV": "baselines.kalman",
    "KalmanIMM": "baselines.kalman",
    "KalmanAdaptive": "baselines.kalman_adaptive",
    "GPTime": "baselines.gp",
    "GPRegression": "baselines.gp",
    "SocialForce": "baselines.social_force",
    "SocialForceGauss": "baselines.social_force",
    "CVAvoid": "baselines.social_force",
}

__all__ = list(_HOMES)


def __getattr__(name: str):
    """A predictor class, its module imported on first use (see the module docstring)."""
    if name in _HOMES:
        return getattr(importlib.import_module(_HOMES[name]), name)
    raise AttributeError(f"module 'baselines' has no attribute {name!r}")
