"""Scenario validation: bad input is refused with an error naming the field; nothing is written."""

from pathlib import Path

import pytest
import yaml

from sim.scenario import ScenarioError, load_scenario

DEFAULT = load_scenario().as_dict()


def _write(tmp_path: Path, data: dict) -> Path:
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _edited(**changes) -> dict:
    data = yaml.safe_load(yaml.safe_dump(DEFAULT))
    for dotted, value in changes.items():
        node = data
        *parents, leaf = dotted.split("__")
        for key in parents:
            node = node[key]
        node[leaf] = value
    return data


def test_default_scenario_is_the_helsinki_c172x_loop():
    sc = load_scenario()
    assert (sc.origin.lat_deg, sc.origin.lon_deg, sc.origin.ground_elevation_m) == (60.1699, 24.9384, 0.0)
    assert sc.airframe == "c172x" and sc.route.altitude_agl_m == 200.0 and sc.duration_s == 600.0
    assert 55 * 0.5144 <= sc.route.speed_mps <= 65 * 0.5144  # 55–65 kt
    assert sc.sensors.imu.grade.value == "consumer" and sc.sensors.imu.rate_hz == 200.0
    assert (sc.sensors.baro.rate_hz, sc.sensors.heading.rate_hz, sc.sensors.odometry.rate_hz) == (25.0, 10.0, 10.0)
    assert sc.seed == 1 and len(sc.route.waypoints_ne_m) >= 4


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"airframe": "b747"}, "airframe"),
        ({"sensors__baro__rate_hz": -5.0}, "sensors.baro.rate_hz"),
        ({"origin__lat_deg": 91.0}, "origin.lat_deg"),
        ({"route__speed_mps": 20.0}, "route.speed_mps"),
    ],
    ids=["unknown-airframe", "negative-rate", "latitude-out-of-range", "speed-below-stall"],
)
def test_bad_value_error_names_the_field_and_writes_nothing(tmp_path, changes, field):
    path = _write(tmp_path, _edited(**changes))
    before = sorted(p.name for p in tmp_path.iterdir())
    with pytest.raises(ScenarioError, match=field.split(".")[-1]) as err:
        load_scenario(path)
    assert str(path) in str(err.value)
    assert field in str(err.value) or field.split(".")[-1] in str(err.value)
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_unknown_yaml_key_is_refused_by_name(tmp_path):
    data = _edited()
    data["wind"]["gust_factor"] = 2.0
    with pytest.raises(ScenarioError, match=r"wind\.gust_factor"):
        load_scenario(_write(tmp_path, data))


def test_missing_file_is_named(tmp_path):
    with pytest.raises(ScenarioError, match="nope.yaml"):
        load_scenario(tmp_path / "nope.yaml")


def test_sensor_faster_than_the_imu_is_refused_by_name(tmp_path):
    with pytest.raises(ScenarioError, match=r"sensors\.baro\.rate_hz=150.0 exceeds sensors\.imu\.rate_hz=100.0"):
        load_scenario(_write(tmp_path, _edited(sensors__baro__rate_hz=150.0, sensors__imu__rate_hz=100.0)))


def test_start_heading_sets_the_initial_yaw():
    from sim.flight import FlightSimulator
    from sim.scenario import scenario_from_dict

    sc = scenario_from_dict(_edited(duration_s=1.0, route__start_heading_deg=135.0))
    sim = FlightSimulator(sc)
    assert sim.fdm["attitude/psi-deg"] == pytest.approx(135.0, abs=0.5)
