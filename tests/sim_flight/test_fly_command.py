"""``navfuse fly``: writes the log, its metadata and a plot; refuses a bad scenario before writing."""

import json

import yaml
from typer.testing import CliRunner

from navfuse.cli import app
from navfuse.records import FlightLog
from sim.scenario import load_scenario


def _scenario_file(tmp_path, **changes):
    data = load_scenario().as_dict()
    data.update(changes)
    path = tmp_path / "short.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_fly_writes_loadable_log_metadata_and_plot(tmp_path):
    out = tmp_path / "run"
    scenario = _scenario_file(tmp_path, duration_s=5.0)
    result = CliRunner().invoke(app, ["fly", str(scenario), "--out", str(out), "--seed", "3"])
    assert result.exit_code == 0, result.output
    log = FlightLog.load(out / "flight.npz")
    assert len(log.truth) == 1001 and len(log.imu) == 1001 and len(log.baro) == 126
    meta = json.loads((out / "flight.json").read_text())
    assert meta["seed"] == 3 and meta["scenario"]["duration_s"] == 5.0 and meta["units"]["f_b"].startswith("m/s^2")
    assert (out / "flight.png").stat().st_size > 20_000
    assert "1001" in result.output and "real time" in result.output


def test_fly_with_a_bad_scenario_exits_2_and_writes_nothing(tmp_path):
    out = tmp_path / "run"
    result = CliRunner().invoke(app, ["fly", str(_scenario_file(tmp_path, airframe="b747")), "--out", str(out)])
    assert result.exit_code == 2
    assert "airframe" in result.output
    assert not out.exists()
