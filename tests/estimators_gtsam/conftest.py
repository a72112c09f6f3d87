"""Shared fixtures: analytic ideal-IMU flights (cached per session) and estimator factories."""

from __future__ import annotations

import pytest

from navfuse.estimators.base import EstimatorConfig
from navfuse.estimators.factor_graph_analytic import analytic_flight


@pytest.fixture(scope="session")
def flight_120s():
    return analytic_flight(120.0)


@pytest.fixture(scope="session")
def flight_600s():
    return analytic_flight(600.0)


@pytest.fixture
def make_estimator():
    """FactorGraphEstimator on the analytic flight's flat, non-rotating Earth."""
    from navfuse.estimators.factor_graph import FactorGraphEstimator

    def make(log, **config):
        cfg = EstimatorConfig(backend="gtsam", earth_rotation=False, **config)
        return FactorGraphEstimator(log.origin, cfg, gravity_mps2=log.metadata["gravity_mps2"])

    return make
