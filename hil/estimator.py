"""The autopilot's position estimate: the plant's EKF2-like wander, now in
:mod:`companion.core.estimator` (pure, ``dt_s`` in) so that the Monte-Carlo simulation
(``companion.core.simulate``) feeds its controller the same estimate the plant does. Re-exported
here for the plant and its tests."""
from companion.core.estimator import DEFAULTS, Estimator

__all__ = ["DEFAULTS", "Estimator"]
