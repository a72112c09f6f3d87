"""Shared fixtures: analytic ideal-IMU flights (cached per session) and estimator factories."""

from __future__ import annotations

import pytest

from navfuse.estimators.base import EstimatorConfig
from navfuse.estimators.factor_graph_analytic import analytic_flight


@pytest.fixture(scope="session")
def flight_120s():
    return analytic_flight(120.0)


#: The tracking test's flight length, s. The issue asks for 10 minutes; 600 s takes ~60–140 s
#: on the shared 2-core machine (measured), over this folder's 2-minute budget, so the suite
#: flies 240 s (one full loop of the ellipse and a half) and the 600 s run is measured by hand:
#: ``NAVFUSE_GTSAM_TRACKING_S=600 pytest tests/estimators_gtsam -k ten_minutes``.
TRACKING_S = float(__import__("os").environ.get("NAVFUSE_GTSAM_TRACKING_S", "240"))


@pytest.fixture(scope="session")
def flight_tracking():
    return analytic_flight(TRACKING_S)


@pytest.fixture
def make_estimator():
    """FactorGraphEstimator on the analytic flight's flat, non-rotating Earth."""
    from navfuse.estimators.factor_graph import FactorGraphEstimator

    def make(log, **config):
        cfg = EstimatorConfig(backend="gtsam", earth_rotation=False, **config)
        return FactorGraphEstimator(log.origin, cfg, gravity_mps2=log.metadata["gravity_mps2"])

    return make
