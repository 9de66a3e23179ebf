"""Clutch-torque estimator: observers (pure) and the CAN service around them."""
from dbc import _compiled as _compiled  # noqa: F401  (compiled kernel or plain Python: decided before any kernel import)
