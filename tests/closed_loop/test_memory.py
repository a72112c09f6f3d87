"""Nothing the closed loop holds grows with flight time: streams go to disk, the metrics are read back a chunk at a time.

Three specifications, each cheap to run:

* the loop keeps no Python container that grows as the aircraft flies (a census of every list,
  dict, set and deque alive at three exposures 10 s apart);
* the metrics of a 1-hour log need no more memory than those of a 10-minute one (tracemalloc
  peak), and far less than the log itself;
* the streamed metrics equal the whole-array computation (numpy on ``np.load`` of the files),
  whatever the chunk size.
"""

from __future__ import annotations

import collections
import gc
import json
import math
import tracemalloc

import numpy as np
import pytest

from tests.closed_loop.conftest import BIASED_STUDY

_SIZED = (list, dict, set, collections.deque, bytearray)


class _Census:
    """A parametric source that, at the given exposures, records the length of every Python
    container alive (keeping a reference, so an id stays the same object)."""

    def __init__(self, inner, times):
        self.inner, self.name, self.times, self.snaps = inner, inner.name, set(times), []

    def exposure_times(self, t0, t1):
        return self.inner.exposure_times(t0, t1)

    def observe(self, t, truth, estimate, origin):
        if t in self.times:
            self.snaps.append({id(o): (o, len(o)) for o in gc.get_objects() if type(o) in _SIZED})
        return self.inner.observe(t, truth, estimate, origin)


def test_the_loop_keeps_no_container_that_grows_with_flight_time(tmp_path):
    from navfuse.closed_loop import ClosedLoopRun, build_fix_source, load_run_scenario, run_config_from_dict

    cfg = run_config_from_dict({**BIASED_STUDY, "duration_s": 32.0, "gnss_denied": [[5.0, None]],
                                "report": {"plots": False, "html": False}})
    census = _Census(build_fix_source(cfg, load_run_scenario(cfg)), (10.0, 20.0, 30.0))
    result = ClosedLoopRun(cfg, tmp_path, fix_source=census, cores=1).run()
    assert result.status == "complete" and len(census.snaps) == 3
    a, b, c = census.snaps
    # a container alive at all three exposures that gained ≥ 3 items in each 10 s is fed at ≥ 0.3 Hz
    # for the whole flight (a 1 Hz bias log, a per-step list); bounded buffers (the replay
    # buffer's epochs, a file's pending lines) fill and empty within an interval
    growing = [(a[k][1], b[k][1], n, type(o).__name__, repr(o)[:100]) for k, (o, n) in c.items()
               if k in a and k in b and a[k][0] is o and b[k][0] is o and b[k][1] - a[k][1] >= 3 and n - b[k][1] >= 3]
    assert growing == []
    # the IMU's once-a-second bias truth went to disk instead: 0 … 32 s
    bias = np.load(tmp_path / "flight" / "imu_bias.npy")
    assert bias["t"].tolist() == list(np.arange(33.0))
    meta = json.loads((tmp_path / "flight" / "metadata.json").read_text())
    assert meta["sensor_constants_truth"]["imu"]["bias_history_file"] == "imu_bias.npy"


def _synthetic_run(folder, scenario, seconds: float, rate_hz: float = 10.0, seed: int = 0):
    """``estimates.npy`` (denied from 60 s) and ``fixes.jsonl`` (1 Hz while denied) of ``seconds`` of flight."""
    from navfuse.closed_loop import ESTIMATE_DTYPE, StreamWriter

    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    n = int(seconds * rate_hz) + 1
    writer = StreamWriter(folder / "estimates.npy", ESTIMATE_DTYPE)
    for start in range(0, n, 5000):  # written in blocks, as the loop does
        rows = np.zeros(min(5000, n - start), ESTIMATE_DTYPE)
        t = (start + np.arange(len(rows))) / rate_hz
        rows["t"] = t
        rows["truth_p_ned"] = np.c_[33.0 * t, 50.0 * np.sin(t / 30.0), np.full(len(t), -200.0)]
        rows["fused_p_ned"] = rows["truth_p_ned"] + rng.normal(0.0, 2.0, (len(t), 3))
        rows["imu_only_p_ned"] = rows["truth_p_ned"] + rng.normal(0.0, 20.0, (len(t), 3))
        rows["fused_cov_p"] = np.eye(3) * 4.0
        rows["fused_var"][:, :3] = 4.0
        rows["denied"] = t >= 60.0
        writer.write(rows)
    writer.close()
    with (folder / "fixes.jsonl").open("w") as fh:
        for t in np.arange(60.0, seconds):
            err = float(abs(rng.normal(0.0, 3.0)))
            fh.write(json.dumps({"t": t, "t_arrival": t + 0.3, "reason": "", "accepted": bool(err < 6.0),
                                 "truth_error_m": err, "truth_outlier": False, "details": {"x": "y" * 200}}) + "\n")
    return folder


@pytest.fixture(scope="module")
def scenario():
    from navfuse.closed_loop import load_run_scenario, run_config_from_dict

    return load_run_scenario(run_config_from_dict({"duration_s": 120.0}))


def test_metrics_of_an_hour_need_no_more_memory_than_of_ten_minutes(tmp_path, scenario):
    from navfuse.closed_loop import run_metrics

    peaks = {}
    for seconds in (600.0, 3600.0):
        folder = _synthetic_run(tmp_path / f"run{seconds:.0f}", scenario, seconds)
        gc.collect()
        tracemalloc.start()
        base = tracemalloc.get_traced_memory()[0]
        m = run_metrics(folder / "estimates.npy", folder / "fixes.jsonl", [(60.0, seconds)], scenario, {})
        peaks[seconds] = tracemalloc.get_traced_memory()[1] - base
        tracemalloc.stop()
        assert m["denied_samples"] == int((seconds - 60.0) * 10) + 1
        assert m["fixes"]["exposures"] == seconds - 60.0
    log_bytes = (tmp_path / "run3600" / "estimates.npy").stat().st_size  # 36 001 rows × 529 B ≈ 19 MB
    assert peaks[3600.0] <= 1.2 * peaks[600.0]  # the acceptance's 1.2× for a 1 h against a 10 min flight
    assert peaks[3600.0] < log_bytes / 10  # loading the log (the previous way) needs its whole size and more


def test_streamed_metrics_equal_the_whole_array_computation(tmp_path, scenario):
    from navfuse import closed_loop as CL

    _synthetic_run(tmp_path, scenario, 200.0, seed=3)
    est = np.load(tmp_path / "estimates.npy")
    est["denied"] = (est["t"] >= 60.0) & ((est["t"] < 100.0) | (est["t"] >= 130.0))  # two windows
    np.save(tmp_path / "estimates.npy", est)
    windows = [(60.0, 100.0), (130.0, 200.0)]
    m = est["denied"]
    d = est[m]
    eh = np.hypot(*(d["fused_p_ned"][:, :2] - d["truth_p_ned"][:, :2]).T)
    ev = np.abs(d["fused_p_ned"][:, 2] - d["truth_p_ned"][:, 2])
    dh = np.hypot(*(d["imu_only_p_ned"][:, :2] - d["truth_p_ned"][:, :2]).T)
    flown = np.sum(np.hypot(*np.diff(d["truth_p_ned"][:, :2], axis=0).T))
    xt = CL.cross_track_m(est["truth_p_ned"][:, :2], scenario)
    e = d["fused_p_ned"] - d["truth_p_ned"]
    nees = np.einsum("ni,nij,nj->n", e, np.linalg.inv(d["fused_cov_p"]), e)
    lines = [json.loads(x) for x in (tmp_path / "fixes.jsonl").read_text().splitlines()]
    fix_err = np.array([x["truth_error_m"] for x in lines])
    rms = lambda x: math.sqrt(np.mean(np.square(x)))  # noqa: E731
    for chunk_rows in (7, 1024, 10**6):
        got = CL.run_metrics(tmp_path / "estimates.npy", tmp_path / "fixes.jsonl", windows, scenario, {}, chunk_rows)
        assert got["denied_samples"] == len(d) == 400 + 700 + 1
        f, i = got["fused"], got["imu_only"]
        assert f["horizontal_rmse_m"] == pytest.approx(rms(eh), rel=1e-12)
        assert f["horizontal_max_m"] == eh.max() and f["final_horizontal_m"] == eh[-1]
        assert f["vertical_rmse_m"] == pytest.approx(rms(ev), rel=1e-12)
        assert f["distance_flown_m"] == pytest.approx(flown, rel=1e-12) == i["distance_flown_m"]
        assert f["drift_pct_of_distance"] == pytest.approx(100.0 * eh[-1] / flown, rel=1e-12)
        assert i["horizontal_rmse_m"] == pytest.approx(rms(dh), rel=1e-12) and i["horizontal_max_m"] == dh.max()
        assert got["cross_track"]["rmse_m"] == pytest.approx(rms(xt[m]), rel=1e-12)
        assert got["cross_track"]["max_m"] == xt[m].max()
        assert got["cross_track"]["rmse_before_denial_m"] == pytest.approx(rms(xt[~m]), rel=1e-12)
        lo, hi = got["consistency"]["nees_band"]
        assert got["consistency"]["nees_mean"] == pytest.approx(nees.mean(), rel=1e-9)
        assert got["consistency"]["nees_in_band_fraction"] == pytest.approx(np.mean((nees >= lo) & (nees <= hi)), abs=1e-12)
        assert got["consistency"]["predicted_horizontal_rms_m"] == pytest.approx(math.sqrt(8.0), rel=1e-12)  # σ² 4 + 4
        fx = got["fixes"]
        assert fx["exposures"] == fx["delivered"] == len(lines) == 140
        assert fx["accepted"] == sum(x["accepted"] for x in lines) and fx["rejected"] == 140 - fx["accepted"]
        assert fx["horizontal_rmse_m"] == pytest.approx(rms(fix_err), rel=1e-12)


def test_the_report_reads_at_most_its_row_budget_every_kth_row(tmp_path, scenario):
    from navfuse.closed_loop import load_estimates

    _synthetic_run(tmp_path, scenario, 2000.0)  # 20 001 rows
    full = np.load(tmp_path / "estimates.npy")
    assert np.array_equal(load_estimates(tmp_path), full)
    assert np.array_equal(load_estimates(tmp_path, max_rows=30_000), full)
    # ⌈20 001 / 5 000⌉ = 5: rows 0, 5, 10 … 20 000 → 4 001 rows, the first and the last kept
    sub = load_estimates(tmp_path, max_rows=5_000)
    assert len(sub) == 4_001 and np.array_equal(sub, full[::5]) and sub["t"][-1] == 2000.0
