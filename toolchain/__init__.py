"""idtool: from logged closed-loop data to a configured, verified physics-based IDS.

The method is Lesi et al., "Intrusion Detection and Localization for Networked Embedded
Control Systems": Kalman residuals for the plant and the (untrusted) controller, context-aware
thresholds, and localization of an attack's target and class from the residual pattern.
"""

__all__ = ["__version__"]

__version__ = "0.1.0"
