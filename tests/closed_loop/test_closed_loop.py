"""The closed loop: guidance follows the fused estimate, the run folder is complete and streamed."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.closed_loop.conftest import BIASED_STUDY, FIX_BIAS_EAST_M


def _window(est, t0, t1):
    return est[(est["t"] >= t0) & (est["t"] <= t1)]


def test_closed_loop_flies_off_the_route_by_the_fix_bias(biased_runs):
    # first leg: start (0, 0) → waypoint (1500, 0) due north, reached at ≈ 45 s; after the reset to the
    # biased fixes (≈ 14 s) the estimate sits 40 m east of the truth, so a closed loop that puts the
    # *estimate* on the leg flies the aircraft 40 m west of the open-loop track
    closed = _window(np.load(biased_runs[True].out_dir / "estimates.npy"), 30.0, 40.0)
    open_ = _window(np.load(biased_runs[False].out_dir / "estimates.npy"), 30.0, 40.0)
    offset = closed["truth_p_ned"][:, 1].mean() - open_["truth_p_ned"][:, 1].mean()
    assert offset == pytest.approx(-FIX_BIAS_EAST_M, abs=6.0)
    for est in (closed, open_):  # the estimate follows the biased fixes in both
        assert (est["fused_p_ned"][:, 1] - est["truth_p_ned"][:, 1]).mean() == pytest.approx(FIX_BIAS_EAST_M, abs=5.0)


def test_open_and_closed_loop_draw_the_same_fix_at_each_exposure(biased_runs):
    lines = {k: [json.loads(x) for x in (r.out_dir / "fixes.jsonl").read_text().splitlines()] for k, r in biased_runs.items()}
    # 1 Hz exposures in the denial [10, 42): t = 10 … 41 → 32 exposures
    assert [x["t"] for x in lines[True]] == [x["t"] for x in lines[False]] == list(np.arange(10.0, 42.0))
    for a, b in zip(lines[True], lines[False]):
        assert a["details"]["drawn_offset_ne_m"] == b["details"]["drawn_offset_ne_m"]
        # the drawn offset is the bias plus N(0, 2 m) noise: within 5σ of (0, 40) m
        assert np.hypot(a["details"]["drawn_offset_ne_m"][0], a["details"]["drawn_offset_ne_m"][1] - FIX_BIAS_EAST_M) < 10.0


def test_run_folder_holds_every_stream_at_its_rate(biased_runs):
    out = biased_runs[True].out_dir
    truth = np.load(out / "flight" / "truth.npy")
    imu = np.load(out / "flight" / "imu.npy")
    baro = np.load(out / "flight" / "baro.npy")
    est = np.load(out / "estimates.npy")
    assert len(truth) == len(imu) == 42 * 200 + 1  # 200 Hz from t = 0 to 42 s inclusive
    assert np.allclose(np.diff(truth["t"]), 0.005)
    assert len(baro) == pytest.approx(42 * 25, abs=2)  # 25 Hz
    assert len(est) == 42 * 10 + 1  # 10 Hz estimates
    assert est["t"][-1] == pytest.approx(42.0)
    assert np.all(est["denied"] == (est["t"] >= 10.0))
    meta = json.loads((out / "flight" / "metadata.json").read_text())
    assert meta["scenario"]["duration_s"] == 42.0 and meta["seed"] == 4
    assert not list(out.rglob("*.part"))  # every stream was closed into its .npy
    aid_rows = (out / "aid_log.csv").read_text().splitlines()
    assert len(aid_rows) - 1 == biased_runs[True].metrics["aid_log_rows"] > 42 * (25 + 10 + 10)  # baro+heading+odometry


def test_metrics_match_the_logged_estimates(biased_runs):
    r = biased_runs[True]
    est = np.load(r.out_dir / "estimates.npy")
    d = est[est["denied"]]
    err = np.hypot(*(d["fused_p_ned"][:, :2] - d["truth_p_ned"][:, :2]).T)
    assert r.metrics["fused"]["horizontal_rmse_m"] == pytest.approx(np.sqrt(np.mean(err**2)))
    assert r.metrics["fused"]["horizontal_max_m"] == pytest.approx(err.max())
    # the fused estimate sits ≈ 40 m off (it believes the biased fixes): RMSE well above 30 m
    assert r.metrics["fused"]["horizontal_rmse_m"] > 30.0
    fixes = r.metrics["fixes"]
    assert fixes["exposures"] == 32 and fixes["delivered"] == 32  # 0.3 s latency: the last (41 s) arrives at 41.3 s
    assert fixes["fix_availability"] == pytest.approx(fixes["accepted"] / 32)
    assert r.metrics["status"] == "complete" and r.metrics["t_reached_s"] == pytest.approx(42.0)


class _InterruptAt:
    """A parametric source that raises KeyboardInterrupt (as Ctrl-C does) at one exposure."""

    def __init__(self, inner, t_stop):
        self.inner, self.t_stop, self.name = inner, t_stop, inner.name

    def exposure_times(self, t0, t1):
        return self.inner.exposure_times(t0, t1)

    def observe(self, t, truth, estimate, origin):
        if t >= self.t_stop:
            raise KeyboardInterrupt
        return self.inner.observe(t, truth, estimate, origin)


def test_ctrl_c_leaves_a_consistent_partial_folder(tmp_path):
    from navfuse.closed_loop import ClosedLoopRun, build_fix_source, load_run_scenario, run_config_from_dict

    cfg = run_config_from_dict({**BIASED_STUDY, "duration_s": 30.0, "gnss_denied": [[5.0, None]]})
    source = _InterruptAt(build_fix_source(cfg, load_run_scenario(cfg)), t_stop=12.0)
    result = ClosedLoopRun(cfg, tmp_path, fix_source=source).run()
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["status"] == "interrupted" and result.status == "interrupted"
    assert m["t_reached_s"] == pytest.approx(12.0)
    assert len(np.load(tmp_path / "flight" / "truth.npy")) == 12 * 200 + 1
    assert len(np.load(tmp_path / "estimates.npy")) == 12 * 10 + 1
    lines = [json.loads(x) for x in (tmp_path / "fixes.jsonl").read_text().splitlines()]
    assert [x["t"] for x in lines] == list(np.arange(5.0, 12.0))  # exposures 5 … 11 s answered
    assert m["fixes"]["exposures"] == 7
    assert not list(tmp_path.rglob("*.part"))


def test_mavlink_output_streams_the_fused_estimate_while_flying(tmp_path):
    import socket

    from pymavlink.dialects.v20 import common as mavlink

    from navfuse.closed_loop import run_config_from_dict, run_study_file

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(0.0)
    port = rx.getsockname()[1]
    cfg = run_config_from_dict({**BIASED_STUDY, "duration_s": 8.0, "gnss_denied": [[4.0, None]],
                                "mavlink": {"output": {"profile": "ardupilot-gps"}, "link": {"url": f"udpout:127.0.0.1:{port}"}}})
    run_study_file(cfg, tmp_path, report=False)
    parser = mavlink.MAVLink(None)
    msgs = []
    while True:
        try:
            data = rx.recv(65535)
        except BlockingIOError:
            break
        msgs += parser.parse_buffer(data) or []
    rx.close()
    gps = [m for m in msgs if m.get_type() == "GPS_INPUT"]
    # the ardupilot-gps profile sends GPS_INPUT at 5 Hz from the estimate: 8 s of flight → ≈ 40
    assert len(gps) >= 30
    est = np.load(tmp_path / "estimates.npy")[-1]
    lat, lon, _ = cfg_origin().to_geodetic(est["fused_p_ned"])
    # the last one went out ≤ 0.2 s before the end: ≤ 7 m at 33 m/s (1e-4 deg ≈ 11 m north, 5.6 m east here)
    assert gps[-1].lat / 1e7 == pytest.approx(float(lat), abs=1e-4)
    assert gps[-1].lon / 1e7 == pytest.approx(float(lon), abs=2e-4)


def cfg_origin():
    from navfuse.records import GeoOrigin

    return GeoOrigin(60.1699, 24.9384, 0.0)  # the default scenario's origin


def test_fix_worker_thread_leaves_the_run_unchanged(biased_runs, tmp_path):
    """Fixes computed in the worker thread (the default) are collected before the step their latency
    reaches: the inline run of the same study gives the same estimates to the last bit and the same fix log."""
    from navfuse.closed_loop import ClosedLoopRun, run_config_from_dict

    threaded = biased_runs[True]
    assert threaded.metrics["timing"]["fix_thread"] is True
    inline = ClosedLoopRun(run_config_from_dict({**BIASED_STUDY, "closed_loop": True}), tmp_path, fix_thread=False).run()
    assert inline.metrics["timing"]["fix_thread"] is False
    a, b = np.load(threaded.out_dir / "estimates.npy"), np.load(inline.out_dir / "estimates.npy")
    assert a.shape == b.shape and a.tobytes() == b.tobytes()
    assert (threaded.out_dir / "fixes.jsonl").read_text() == (inline.out_dir / "fixes.jsonl").read_text()
    # the CPU breakdown covers the loop: its parts sum to at most the process CPU of the loop
    t = inline.metrics["timing"]
    parts = t["cpu_s"]
    assert {"flight", "estimator", "logging", "fix_source"} <= set(parts) and all(v >= 0 for v in parts.values())
    assert parts["flight"] > 0 and parts["estimator"] > 0
    assert sum(parts.values()) <= t["loop_cpu_s"] + 0.05
    assert t["cpu_per_sim_s"]["estimator"] == pytest.approx(parts["estimator"] / inline.metrics["t_reached_s"])
