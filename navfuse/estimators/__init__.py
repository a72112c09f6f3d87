"""Navigation estimators: one interface (:mod:`.base`), two backends (``eskf``, ``gtsam``).

``create(origin, config)`` builds the backend ``config.backend`` names; the backend
module is imported only then (the factor graph pulls in gtsam).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from navfuse.estimators.base import Estimator, EstimatorConfig
    from navfuse.records import GeoOrigin


def create(origin: "GeoOrigin", config: "EstimatorConfig | None" = None) -> "Estimator":
    """The estimator ``config.backend`` names (``"eskf"`` or ``"gtsam"``), anchored at ``origin``."""
    from navfuse.estimators.base import EstimatorConfig

    config = config or EstimatorConfig()
    if config.backend == "eskf":
        from navfuse.estimators.eskf import EskfEstimator

        return EskfEstimator(origin, config)
    if config.backend == "gtsam":
        from navfuse.estimators.factor_graph import FactorGraphEstimator

        return FactorGraphEstimator(origin, config)
    raise ValueError(f"EstimatorConfig.backend={config.backend!r}: expected 'eskf' or 'gtsam'")
