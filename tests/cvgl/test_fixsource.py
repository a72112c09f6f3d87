"""The CVGL fix source over a small gallery (tiny model, 3 × 3 tiles): fixes from frames
rendered along the truth, what it does outside the gallery, and bad input."""

from __future__ import annotations

import numpy as np
import pytest

from tests.cvgl.conftest import AREA_CENTRE_NE

YAW = np.radians(40.0)


def _truth(north, east, alt, yaw=YAW, t=5.0):
    from navfuse.records import TRUTH_DTYPE

    s = np.zeros((), TRUTH_DTYPE)
    s["t"] = t
    s["p_ned"] = (north, east, -alt)
    s["q_nb"] = (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))
    s["h_agl_m"] = alt
    return s


def _estimate(truth, origin, dp=(12.0, -7.0, 2.0), dyaw=np.radians(1.5), sigma_p=15.0, cov=None):
    from navfuse.records import NavEstimate

    yaw = YAW + dyaw
    if cov is None:
        cov = np.diag([sigma_p**2, sigma_p**2, 4.0] + [0.25] * 3 + [np.radians(0.5) ** 2] * 2 + [np.radians(2.0) ** 2] + [1e-4] * 6)
    return NavEstimate(t=float(truth["t"]), origin=origin, p_ned=truth["p_ned"] + np.asarray(dp), v_ned=np.zeros(3),
                       q_nb=np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]), b_a=np.zeros(3), b_g=np.zeros(3), cov=cov)


@pytest.fixture(scope="module")
def source(city, tiny_model, area):
    from mgs2net.localize import FrameLocalizer, LocalizerConfig
    from navfuse.fixsources.cvgl import CvglFixSource, CvglSourceConfig

    # each test here judges one frame: no error correlation with the frame of the test before
    config = CvglSourceConfig(model="unused", latency_s=0.3, localizer=LocalizerConfig(min_sharpness=0.0), error_correlation_m=0.0)
    localizer = FrameLocalizer(tiny_model, area["gallery"], area["map"], config.localizer, config.registration)
    return CvglFixSource(config, city, localizer)


def test_source_is_an_interactive_fix_source(source):
    from navfuse.fixsources import InteractiveFixSource

    assert isinstance(source, InteractiveFixSource)
    np.testing.assert_allclose(source.exposure_times(0.2, 4.0), [1.0, 2.0, 3.0])


def test_frame_over_the_gallery_gives_a_ground_point_fix(source, city):
    n, e = AREA_CENTRE_NE
    truth = _truth(n + 20.0, e - 30.0, 180.0)
    out = source.observe(5.0, truth, _estimate(truth, city.origin), city.origin)
    assert out.reason == "", out.details
    fix = out.fix
    assert fix.t_arrival == pytest.approx(5.3)
    gp = fix.ground_point
    # nadir camera: the optical axis meets the ground straight below the truth position
    truth_ne = city.origin.to_ned(gp.lat_deg, gp.lon_deg, 0.0)[:2]
    assert np.hypot(truth_ne[0] - (n + 20.0), truth_ne[1] - (e - 30.0)) < 1.5
    np.testing.assert_allclose(gp.ray_c, [0.0, 0.0, 1.0])
    # nadir mount, written by hand: image right = right wing, image down = aft, axis = down
    np.testing.assert_allclose(gp.R_bc_mount, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    assert gp.stabilized is True
    assert abs(np.degrees(fix.yaw_rad - YAW)) < 1.0  # the estimate's yaw was 1.5° off
    assert np.all(np.linalg.eigvalsh(gp.cov_ne_m2) > 0)
    assert fix.provenance.search_mode == "prior"
    assert out.details["truth_ground_error_m"] < 3.0


def test_frame_outside_the_gallery_gets_no_fix_or_low_confidence(source, city):
    truth = _truth(1500.0, 1500.0, 200.0)  # 2 km from the 400 m area
    near = source.observe(5.0, truth, _estimate(truth, city.origin), city.origin)
    assert near.fix is None and near.reason == "no_candidate"
    # a wrong prior that points into the gallery: no consistent match may pass confidently
    wrong = _estimate(truth, city.origin, dp=(AREA_CENTRE_NE[0] - 1500.0, AREA_CENTRE_NE[1] - 1500.0, 0.0), sigma_p=80.0)
    out = source.observe(5.0, truth, wrong, city.origin)
    assert out.fix is None or out.fix.confidence < 0.5


def test_bad_input_gives_an_invalid_outcome_never_an_exception(source, city):
    n, e = AREA_CENTRE_NE
    truth = _truth(n, e, 200.0)
    est = _estimate(truth, city.origin)
    assert source.observe(5.0, truth, None, city.origin).reason == "no_estimate"
    nan_cov = est.cov.copy()
    nan_cov[0, 0] = np.nan
    out = source.observe(5.0, truth, _estimate(truth, city.origin, cov=nan_cov), city.origin)
    assert out.fix is None and out.reason == "bad_input" and "covariance" in out.details["error"]
    rgb = np.zeros((256, 256, 3), np.uint8)
    depth = np.full((256, 256), 200.0, np.float32)
    small = source.measure(5.0, rgb[:100], depth[:100], est, city.origin)
    assert small.reason == "bad_input" and "frame shape" in small.details["error"]
    depth[10, 10] = np.nan
    assert source.measure(5.0, rgb, depth, est, city.origin).reason == "bad_input"


def test_gallery_of_another_model_is_refused(area, tiny_model):
    from mgs2net.index import Gallery, GalleryModelMismatch
    from mgs2net.localize import FrameLocalizer
    from mgs2net.model.net import MGS2Net
    from mgs2net.model.presets import get_preset

    import torch

    with torch.random.fork_rng():
        torch.manual_seed(1)
        other = MGS2Net(get_preset("tiny")[0]).eval()
    with pytest.raises(GalleryModelMismatch, match="recompute"):
        FrameLocalizer(other, area["gallery"], area["map"])
    saved = next(area["cache"].glob("gallery-*.npz"))
    from mgs2net.index import model_fingerprint

    with pytest.raises(GalleryModelMismatch):
        Gallery.load(saved, expected_model_hash=model_fingerprint(other))
    assert Gallery.load(saved, expected_model_hash=model_fingerprint(tiny_model)).tile_ids == area["gallery"].tile_ids


def test_empty_gallery_is_a_clear_error():
    from mgs2net.index import Gallery, GalleryError

    with pytest.raises(GalleryError, match="empty"):
        Gallery(np.zeros((0, 16), np.float32), [], np.zeros((0, 2)), 200.0, 1.0, 100.0, {}, "abc")


def test_confidence_is_monotone_in_the_margin_and_survives_save_and_reload(area, tiny_model, tmp_path):
    from mgs2net.calibration import ConfidenceCalibration
    from mgs2net.localize import FrameLocalizer

    # hand-made calibration: margin 0 → 0.1, 0.1 → 0.9 (linear between, flat beyond)
    ConfidenceCalibration((0.0, 0.1), (0.1, 0.9), 100).save(tmp_path / "cal.json")
    cal = ConfidenceCalibration.load(tmp_path / "cal.json")
    loc = FrameLocalizer(tiny_model, area["gallery"], area["map"], calibration=cal)
    margins = np.linspace(-0.05, 0.2, 26)
    conf = np.array([loc.confidence(m, None)[0] for m in margins])
    assert np.all(np.diff(conf) >= 0)
    assert loc.confidence(0.05, None)[0] == pytest.approx(0.5)
    assert loc.confidence(0.3, None)[0] == pytest.approx(0.9)


def test_saved_fix_calibration_is_loaded_by_the_config_and_sets_the_confidence(area, city, tiny_model, tmp_path):
    from mgs2net.calibration import ConfidenceCalibration, FixCalibration, RegistrationAwareCalibration
    from mgs2net.index import model_fingerprint
    from mgs2net.localize import LocalizerConfig
    from navfuse.fixsources.cvgl import CvglFixSource, CvglSourceConfig

    gallery = next(area["cache"].glob("gallery-*.npz"))
    geomap = next(area["cache"].glob("map-*.npz"))
    margin_only = ConfidenceCalibration((0.0, 0.1), (0.1, 0.9), 100)
    # hand-made: z = registration score, mapped 1:1 on [0, 1] — the confidence is the ECC coefficient
    with_reg = RegistrationAwareCalibration((0.0, 1.0, 0.0), 0.0, ConfidenceCalibration((0.0, 1.0), (0.0, 1.0), 100), "top2")
    path = FixCalibration(margin_only, with_reg, "with_registration", "top2", model_fingerprint(tiny_model)).save(tmp_path / "cal.json")
    loc_cfg = LocalizerConfig(min_sharpness=0.0, confidence_margin="non_neighbour")
    config = CvglSourceConfig(model="unused", gallery=str(gallery), map=str(geomap), calibration=str(path), localizer=loc_cfg)
    source = CvglFixSource.from_config(config, city, model=tiny_model)
    assert source.localizer.registration_calibration == with_reg
    assert source.localizer.config.confidence_margin == "top2"  # the margin the calibration was fitted on
    n, e = AREA_CENTRE_NE
    truth = _truth(n + 20.0, e - 30.0, 180.0)
    out = source.observe(5.0, truth, _estimate(truth, city.origin), city.origin)
    assert out.reason == "", out.details
    assert out.fix.confidence == pytest.approx(out.details["registration_score"], abs=1e-9)
    assert out.details["margin_confidence"] == pytest.approx(margin_only(out.details["margin_top2"]))
    # the margin-only calibration of the same file, on request
    only = CvglFixSource.from_config(config.model_copy(update={"calibration_kind": "margin_only"}), city, model=tiny_model)
    assert only.localizer.registration_calibration is None and only.localizer.calibration == margin_only
    # fitted on another model's margins: refused
    FixCalibration(margin_only, with_reg, "with_registration", "top2", "0123456789abcdef").save(tmp_path / "other.json")
    with pytest.raises(ValueError, match="refit"):
        CvglFixSource.from_config(config.model_copy(update={"calibration": str(tmp_path / "other.json")}), city, model=tiny_model)


def _cov_with_yaw_sigma(sigma_deg: float, sigma_p: float = 15.0) -> np.ndarray:
    return np.diag([sigma_p**2, sigma_p**2, 4.0] + [0.25] * 3 + [np.radians(0.1) ** 2] * 2 + [np.radians(sigma_deg) ** 2] + [1e-4] * 6)


@pytest.mark.parametrize("yaw_sigma_deg, yaw_error_deg", [(0.2, 0.4), (1.0, 2.5)])
def test_rotation_sweep_follows_the_estimates_yaw_sigma_and_still_finds_the_yaw(source, city, yaw_sigma_deg, yaw_error_deg):
    n, e = AREA_CENTRE_NE
    truth = _truth(n + 20.0, e - 30.0, 180.0)
    est = _estimate(truth, city.origin, dyaw=np.radians(yaw_error_deg), cov=_cov_with_yaw_sigma(yaw_sigma_deg))
    out = source.observe(5.0, truth, est, city.origin)
    # ± (3σ + one 1.5° coarse step) of the largest attitude σ, by hand: 2.1° and 4.5°, below the 6° cap
    assert out.details["sweep_deg"] == pytest.approx(3.0 * yaw_sigma_deg + 1.5)
    assert out.reason == "", out.details
    assert abs(np.degrees(out.fix.yaw_rad - YAW)) < 0.6 * yaw_error_deg
    assert out.details["truth_ground_error_m"] < 3.0


def test_rotation_sweep_is_capped_and_can_be_switched_off(source, city):
    n, e = AREA_CENTRE_NE
    truth = _truth(n + 20.0, e - 30.0, 180.0)
    wide = source.observe(5.0, truth, _estimate(truth, city.origin, cov=_cov_with_yaw_sigma(5.0)), city.origin)
    assert wide.details["sweep_deg"] == pytest.approx(6.0)  # the registration's own ± sweep_deg
    loc = source.localizer
    old = loc.config
    loc.config = old.model_copy(update={"sweep_sigma_k": None})
    try:
        fixed = source.observe(5.0, truth, _estimate(truth, city.origin, cov=_cov_with_yaw_sigma(0.2)), city.origin)
    finally:
        loc.config = old
    assert fixed.details["sweep_deg"] == pytest.approx(6.0)


def _without_timings(details: dict) -> dict:
    return {k: v for k, v in details.items() if k != "ms"}


@pytest.mark.parametrize("yaw_sigma_deg, yaw_error_deg", [(0.5, 1.5), (0.2, 4.0)])
def test_two_lanes_give_the_one_lane_fix_bit_for_bit_and_sweep_beside_the_descriptor(source, city, monkeypatch,
                                                                                      yaw_sigma_deg, yaw_error_deg):
    """The fix worker's lanes (sim.lanes): the candidates' coarse sweeps run on another thread
    while the descriptor is computed, the sweep's rotations are dealt to both threads, and the
    refined candidate continues from its coarse sweep; the fix is the one-lane fix to the bit."""
    import threading

    import mgs2net.localize as L
    import sim.lanes as lanes

    n, e = AREA_CENTRE_NE
    truth = _truth(n + 20.0, e - 30.0, 180.0)
    # the second case: the yaw error lies outside the σ-bounded sweep (± 2.1°), which a sweep of the
    # registration's full ± 6° on either lane would find
    est = _estimate(truth, city.origin, dyaw=np.radians(yaw_error_deg), cov=_cov_with_yaw_sigma(yaw_sigma_deg))
    one = source.observe(5.0, truth, est, city.origin)
    coarse_threads = []
    real_register = L.register

    def counting(*args, **kwargs):
        if kwargs.get("coarse_only"):
            coarse_threads.append(threading.current_thread().name)
        return real_register(*args, **kwargs)

    monkeypatch.setattr(L, "register", counting)
    lanes.set_lanes(2)
    try:
        two = source.observe(5.0, truth, est, city.origin)
    finally:
        lanes.set_lanes(1)
    assert two.reason == one.reason and _without_timings(two.details) == _without_timings(one.details)
    assert any(name.startswith("navfuse-lane") for name in coarse_threads), coarse_threads
    if yaw_error_deg > 3.0 * yaw_sigma_deg + 1.5:
        return
    assert one.reason == "" and two.reason == ""
    assert two.fix.lat_deg == one.fix.lat_deg and two.fix.lon_deg == one.fix.lon_deg
    assert two.fix.yaw_rad == one.fix.yaw_rad and two.fix.confidence == one.fix.confidence
    assert np.array_equal(two.fix.ground_point.cov_ne_m2, one.fix.ground_point.cov_ne_m2)
    assert _without_timings(two.details) == _without_timings(one.details)
    # a prior search over this 3 × 3 gallery holds several tiles: some were swept beside the descriptor
    assert any(name.startswith("navfuse-lane") for name in coarse_threads), coarse_threads


def test_the_descriptor_runs_through_a_trace_that_gives_the_eager_descriptor(source):
    import torch

    loc = source.localizer
    rng = np.random.default_rng(8)
    views = [rng.integers(0, 255, (160, 160, 3), dtype=np.uint8) for _ in range(3)]
    depth = np.full((160, 160), 180.0, np.float32)
    loc._traced.clear()
    descs = [loc.describe(v, depth) for v in views]  # the first call traces
    assert any(t is not None for t in loc._traced.values()), "the tiny model could not be traced"
    model = loc.model
    with torch.inference_mode():
        for v, d in zip(views, descs):
            from mgs2net.data.common import resize_depth
            from mgs2net.localize import image_tensor

            size = model.config.img_size_test
            dep = resize_depth(depth, size)[None] if getattr(model.config, "uses_depth", False) else None
            eager = model(image_tensor(v, size)[None], dep).descriptor[0].numpy()
            assert np.array_equal(d, eager)


def test_a_trace_that_differs_from_the_eager_pass_is_not_used(source, monkeypatch):
    import torch

    import mgs2net.localize as L
    from mgs2net.data.common import resize_depth

    loc = source.localizer
    size = loc.model.config.img_size_test
    view = np.full((160, 160, 3), 90, np.uint8)
    depth = np.full((160, 160), 150.0, np.float32)
    image = L.image_tensor(view, size)[None]
    dep = resize_depth(depth, size)[None] if getattr(loc.model.config, "uses_depth", False) else None
    with torch.inference_mode():
        eager = loc.model(image, dep).descriptor
    # the check: a trace is kept only when it reproduces the eager descriptor exactly
    assert L._trace_descriptor(loc.model, image, dep, eager + 1e-6) is None
    assert L._trace_descriptor(loc.model, image, dep, eager) is not None
    # refused (or not traceable): the eager pass runs on every frame
    monkeypatch.setattr(L, "_trace_descriptor", lambda *a: None)
    loc._traced.clear()
    first, again = loc.describe(view, depth), loc.describe(view, depth)
    assert list(loc._traced.values()) == [None]
    assert np.array_equal(first, eager[0].numpy()) and np.array_equal(again, first)


# ------------------------------------------------------------------ correlated errors between fixes
@pytest.mark.parametrize("rho", [0.3, 0.72, 0.9])
def test_inflated_fixes_report_the_gls_variance_of_gauss_markov_errors(rho):
    """n fixes of a state that stays put, errors AR(1) with correlation ρ between neighbours.
    Brute force: the GLS variance (1ᵀΣ⁻¹1)⁻¹ of Σ_ij = ρ^|i−j|. Sequential fusion of the
    inflated fixes reports it exactly, and the actual variance of what that fusion computes
    (weights w, wᵀΣw) is within 20 % of what it reports; fused as independent the actual
    variance is ≥ 1.3× the reported one."""
    from navfuse.fixsources.cvgl import correlated_error_inflation

    d = -40.0 * np.log(rho)  # the ground shift that gives ρ at the default 40 m
    factor, got_rho = correlated_error_inflation(d, 40.0, 1e9)
    assert got_rho == pytest.approx(rho)
    assert factor == pytest.approx((1 + rho) / (1 - rho))
    for n in (2, 4, 10, 50):
        sigma = rho ** np.abs(np.subtract.outer(np.arange(n), np.arange(n)))
        one = np.ones(n)
        gls = 1.0 / (one @ np.linalg.solve(sigma, one))
        info = np.r_[1.0, np.full(n - 1, 1.0 / factor)]  # first fix full, later ones inflated
        reported = 1.0 / info.sum()
        w = info / info.sum()
        assert reported == pytest.approx(gls, rel=1e-9)
        assert 1.0 <= (w @ sigma @ w) / reported < 1.2
        if n >= 4:
            assert (one @ sigma @ one / n**2) / (1.0 / n) >= 1.3  # independent: overconfident


def test_inflation_edges():
    from navfuse.fixsources.cvgl import correlated_error_inflation

    assert correlated_error_inflation(None, 40.0, 25.0) == (1.0, 0.0)  # the first fix
    assert correlated_error_inflation(30.0, 0.0, 25.0) == (1.0, 0.0)  # switched off
    assert correlated_error_inflation(0.0, 40.0, 25.0)[0] == 25.0  # the same ground: capped
    f, rho = correlated_error_inflation(40.0, 40.0, 25.0)
    assert rho == pytest.approx(np.exp(-1.0)) and f == pytest.approx((1 + np.exp(-1)) / (1 - np.exp(-1)))  # 2.164
    assert correlated_error_inflation(400.0, 40.0, 25.0)[0] == pytest.approx(1.0, abs=1e-4)  # far apart


def test_a_fix_over_the_ground_of_the_one_before_is_inflated_by_the_correlation(city, tiny_model, area):
    """Two exposures 20 m apart: the second fix's covariances are the uncorrelated source's times
    (1 + ρ)/(1 − ρ), ρ = exp(−d/40 m) with d the measured ground points' distance; a fix far
    from the one before is not inflated; the record names d, ρ and the factor."""
    from mgs2net.localize import FrameLocalizer, LocalizerConfig
    from navfuse.fixsources.cvgl import CvglFixSource, CvglSourceConfig

    def make(correlation_m):
        config = CvglSourceConfig(model="unused", localizer=LocalizerConfig(min_sharpness=0.0), error_correlation_m=correlation_m)
        return CvglFixSource(config, city, FrameLocalizer(tiny_model, area["gallery"], area["map"], config.localizer,
                                                          config.registration))

    n, e = AREA_CENTRE_NE
    truths = [_truth(n + 10.0, e - 10.0, 180.0, t=5.0), _truth(n + 10.0, e + 10.0, 180.0, t=6.0)]
    correlated, independent = make(40.0), make(0.0)
    got = [correlated.observe(float(tr["t"]), tr, _estimate(tr, city.origin), city.origin) for tr in truths]
    ref = [independent.observe(float(tr["t"]), tr, _estimate(tr, city.origin), city.origin) for tr in truths]
    assert all(o.reason == "" for o in got + ref), [o.details for o in got + ref]
    np.testing.assert_array_equal(got[0].fix.cov_ne, ref[0].fix.cov_ne)  # the first fix: nothing before it
    assert got[0].details["error_correlation"] == {"ground_shift_m": None, "rho": 0.0, "inflation": 1.0}
    g = [np.asarray(city.origin.to_ned(o.fix.ground_point.lat_deg, o.fix.ground_point.lon_deg, o.fix.ground_point.alt_m))[:2]
         for o in got]
    d = float(np.hypot(*(g[1] - g[0])))
    assert 15.0 < d < 25.0  # the camera moved 20 m east
    factor = (1 + np.exp(-d / 40.0)) / (1 - np.exp(-d / 40.0))
    record = got[1].details["error_correlation"]
    assert record["ground_shift_m"] == pytest.approx(d, abs=0.01) and record["inflation"] == pytest.approx(factor, rel=1e-3)
    np.testing.assert_allclose(got[1].fix.cov_ne, ref[1].fix.cov_ne * record["inflation"], rtol=1e-12)
    np.testing.assert_allclose(got[1].fix.ground_point.cov_ne_m2, ref[1].fix.ground_point.cov_ne_m2 * record["inflation"],
                               rtol=1e-12)
    assert got[1].fix.provenance.details["error_correlation"] == record
    far = _truth(n - 150.0, e - 150.0, 180.0, t=7.0)
    out = correlated.observe(7.0, far, _estimate(far, city.origin), city.origin)
    if out.fix is not None:  # 200 m away: ρ ≈ 0.007
        assert out.details["error_correlation"]["inflation"] < 1.02
