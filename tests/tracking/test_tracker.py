"""The tracker's maths: static truth, a jump, a curved approach, what counts as evidence."""

from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np
import pytest

from appliance.catalogue import load_catalogue
from appliance.domain import DetectionRequest, DetectionResult, Pose, ResultCode
from appliance.pose.validity import Envelope
from appliance.tracking.kalman import CarrierFilter, MotionNoise, measurement
from appliance.tracking.settings import TrackingSettings
from appliance.tracking.tracker import TRACK_CHECK, ApproachTracker, chi2_quantile, evidence_rows

FPS = 15.0


@pytest.fixture(scope="module")
def catalogue():
    return load_catalogue()


def _tracker(catalogue, **settings) -> ApproachTracker:
    return ApproachTracker(TrackingSettings(**settings), catalogue, Envelope())


def _frame(rng, truth: Pose, sigma: Pose, code=ResultCode.LOW_CONFIDENCE, failed=("yaw_uncertainty",)):
    """A frame's result and raw pose: the truth plus noise of the stated sigma."""
    raw = Pose(truth.depth_mm + rng.normal(0, sigma.depth_mm), truth.offset_mm + rng.normal(0, sigma.offset_mm),
               truth.yaw_deg + rng.normal(0, sigma.yaw_deg))
    pose = raw if code is ResultCode.OK else None
    return DetectionResult(code, pose, uncertainty=sigma, failed_checks=() if code is ResultCode.OK else failed), raw


def test_chi_square_quantiles_match_the_tables():
    assert chi2_quantile(0.999, 3) == pytest.approx(16.266, abs=1e-3)
    assert chi2_quantile(0.95, 3) == pytest.approx(7.815, abs=1e-3)
    assert chi2_quantile(0.999, 2) == pytest.approx(13.816, abs=1e-3)


def test_a_standing_vehicle_converges_on_the_static_truth_and_becomes_valid(catalogue):
    """Frames each too uncertain in yaw to be valid alone fuse into a valid pose near the truth."""
    rng = np.random.default_rng(1)
    code = catalogue.by_name("klt_6280").code
    truth = Pose(2500.0, 40.0, 3.0)
    sigma = Pose(3.0, 4.0, 0.6)  # 3 x 0.6 deg > 1 deg: no single frame is valid
    tracker = _tracker(catalogue, max_effective_frames=1000)
    request = DetectionRequest(code, truth, 7, True)
    out = [tracker.update(request, k / FPS, *_frame(rng, truth, sigma)) for k in range(40)]
    assert [f.event for f in out[:2]] == ["started", "fused"]
    assert not any(f.single.valid for f in out)
    first_valid = next(k for k, f in enumerate(out) if f.result.valid)
    assert first_valid >= 3  # yaw sigma must drop from 0.6 to 1/3 deg: at least (0.6 * 3)^2 ~ 3 frames
    last = out[-1]
    assert last.fused_valid and last.result.code is ResultCode.OK and last.frames == 40
    err = last.result.pose.minus(truth)
    assert abs(err.yaw_deg) < 3 * last.sigma.yaw_deg and last.sigma.yaw_deg < 0.6 / 2
    assert abs(err.depth_mm) < 3 * last.sigma.depth_mm and abs(err.offset_mm) < 3 * last.sigma.offset_mm
    assert tracker.resets == 0


def test_correlated_noise_floor_limits_how_far_fusion_shrinks_the_uncertainty(catalogue):
    rng = np.random.default_rng(2)
    code = catalogue.by_name("euro_pallet").code
    truth = Pose(2800.0, 0.0, 0.0)
    sigma = Pose(3.0, 4.0, 0.8)
    request = DetectionRequest(code, truth, 1, True)
    for n, valid in ((4, False), (16, True)):
        tracker = _tracker(catalogue, max_effective_frames=n)
        for k in range(60):
            last = tracker.update(request, k / FPS, *_frame(rng, truth, sigma))
        assert last.sigma.yaw_deg >= 0.8 / math.sqrt(n) - 1e-9
        assert last.result.valid is valid  # 0.8 / 2 = 0.4 deg: 3 x 0.4 > 1; 0.8 / 4: fits


def test_the_cameras_systematic_depth_error_is_not_averaged_away_by_fusion(catalogue):
    """Every frame of a scene has the same depth scale error: fusing 60 frames must not make a pose
    valid whose camera alone is uncertain beyond the depth tolerance (an uncalibrated D455)."""
    code = catalogue.by_name("euro_pallet").code
    truth = Pose(2000.0, 0.0, 0.0)
    request = DetectionRequest(code, truth, 3, True)
    for camera_depth_mm, valid in ((20.0, False), (0.0, True)):  # 1 % of 2 m, one sigma; none
        rng = np.random.default_rng(4)
        camera = Pose(camera_depth_mm, 0.0, 0.0)
        total = Pose(math.hypot(3.0, camera_depth_mm), 4.0, 0.8)
        tracker = _tracker(catalogue)
        for k in range(60):
            result, raw = _frame(rng, truth, total, failed=("depth_uncertainty", "yaw_uncertainty"))
            last = tracker.update(request, k / FPS, dataclasses.replace(result, camera_uncertainty=camera), raw)
        assert last.result.valid is valid
        assert last.sigma.depth_mm >= camera_depth_mm


def test_a_jump_is_refused_then_resets_the_track(catalogue, caplog):
    """The carrier bumped 80 mm: the first frame after is refused (not valid), the next starts a new track."""
    rng = np.random.default_rng(3)
    code = catalogue.by_name("euro_pallet").code
    truth = Pose(1500.0, 0.0, 0.0)
    sigma = Pose(1.0, 2.0, 0.2)
    tracker = _tracker(catalogue)
    request = DetectionRequest(code, truth, 2, True)
    for k in range(10):
        f = tracker.update(request, k / FPS, *_frame(rng, truth, sigma, ResultCode.OK))
    assert f.fused_valid
    bumped = Pose(1500.0, 80.0, 2.0)
    with caplog.at_level(logging.WARNING, logger="appliance.tracking.tracker"):
        refused = tracker.update(request, 10 / FPS, *_frame(rng, bumped, sigma, ResultCode.OK))
        reset = tracker.update(request, 11 / FPS, *_frame(rng, bumped, sigma, ResultCode.OK))
    assert refused.event == "rejected" and not refused.result.valid and refused.single.valid
    assert refused.result.code is ResultCode.LOW_CONFIDENCE and TRACK_CHECK in refused.result.failed_checks
    assert "disagrees with the track" in refused.result.detail
    assert reset.event == "reset" and reset.frames == 1 and tracker.resets == 1
    assert reset.result.valid and not reset.fused_valid  # the frame alone is valid; the new track too young
    assert any("track reset" in r.getMessage() for r in caplog.records)
    for k in range(12, 16):
        f = tracker.update(request, k / FPS, *_frame(rng, bumped, sigma, ResultCode.OK))
    assert f.fused_valid and abs(f.result.pose.offset_mm - 80.0) < 5.0


def test_repeated_resets_are_logged_once_per_request(catalogue, caplog):
    rng = np.random.default_rng(4)
    code = catalogue.by_name("euro_pallet").code
    sigma = Pose(1.0, 2.0, 0.2)
    tracker = _tracker(catalogue, reset_after_rejected=1)
    request = DetectionRequest(code, Pose(1500.0, 0.0, 0.0), 3, True)
    with caplog.at_level(logging.WARNING, logger="appliance.tracking.tracker"):
        for k in range(20):  # the carrier seems to jump 200 mm every frame
            tracker.update(request, k / FPS, *_frame(rng, Pose(1500.0, 200.0 * (k % 2), 0.0), sigma, ResultCode.OK))
    assert tracker.resets == 19
    assert sum("track reset" in r.getMessage() for r in caplog.records) == 1


def _curved_truth(k: int, speed_mm_s: float = 600.0, yaw_rate_deg_s: float = 8.0) -> Pose:
    """Carrier pose in the vehicle frame while the vehicle drives an arc towards a carrier at the world origin."""
    t = k / FPS
    w = math.radians(yaw_rate_deg_s)
    # vehicle in the world: start at (-3000, -600), heading 0, constant speed and yaw rate
    x = -3000.0 + speed_mm_s * math.sin(w * t) / w
    y = -600.0 + speed_mm_s * (1 - math.cos(w * t)) / w
    heading = w * t
    dx, dy = -x, -y
    c, s = math.cos(heading), math.sin(heading)
    return Pose(c * dx + s * dy, -s * dx + c * dy, -math.degrees(heading))


def test_the_motion_model_follows_a_curved_approach(catalogue):
    rng = np.random.default_rng(5)
    code = catalogue.by_name("industrial_pallet").code
    sigma = Pose(2.0, 3.0, 0.5)
    tracker = _tracker(catalogue)
    out = []
    for k in range(50):
        truth = _curved_truth(k)
        request = DetectionRequest(code, truth, 4, True)
        out.append((tracker.update(request, k / FPS, *_frame(rng, truth, sigma)), truth))
    assert tracker.resets == 0 and not any(f.event == "rejected" for f, _ in out)
    late = out[20:]
    assert all(f.fused_valid for f, _ in late)
    errors = np.array([[abs(e.depth_mm), abs(e.offset_mm), abs(e.yaw_deg)]
                       for e in (f.result.pose.minus(t) for f, t in late)])
    assert errors[:, 0].mean() < sigma.depth_mm and errors[:, 1].mean() < sigma.offset_mm
    assert errors[:, 2].mean() < sigma.yaw_deg / 2
    flt = tracker._track.filter
    assert flt.speed_mm_s() == pytest.approx(600.0, rel=0.1)
    assert math.degrees(flt.x[5]) == pytest.approx(8.0, abs=1.5)


def test_a_constant_velocity_model_without_yaw_rate_would_lose_the_curve():
    """The same arc through a filter whose yaw rate is pinned at zero misses the gate: the yaw rate matters."""
    rng = np.random.default_rng(6)
    sigma = Pose(2.0, 3.0, 0.5)
    pinned = MotionNoise(150.0, 1e-9, 1000.0, 1e-9)
    z, R = measurement(_curved_truth(0), sigma)
    f = CarrierFilter(z, R, 0.0, pinned)
    worst = 0.0
    for k in range(1, 50):
        truth = _curved_truth(k)
        noisy = Pose(truth.depth_mm + rng.normal(0, 2), truth.offset_mm + rng.normal(0, 3),
                     truth.yaw_deg + rng.normal(0, 0.5))
        z, R = measurement(noisy, sigma)
        f.predict(k / FPS)
        worst = max(worst, f.innovation(z, R)[2])
        f.update(z, R)
    assert worst > chi2_quantile(0.999, 3)


def test_what_counts_as_evidence():
    sigma = Pose(1.0, 1.0, 1.0)
    raw = Pose(1000.0, 0.0, 0.0)
    ok = DetectionResult(ResultCode.OK, raw, uncertainty=sigma)
    assert evidence_rows(ok, raw) == (0, 1, 2)
    only_yaw = DetectionResult(ResultCode.LOW_CONFIDENCE, uncertainty=sigma, failed_checks=("yaw_uncertainty",))
    assert evidence_rows(only_yaw, raw) == (0, 1, 2)
    edges = DetectionResult(ResultCode.LOW_CONFIDENCE, uncertainty=sigma, failed_checks=("edges", "yaw_uncertainty"))
    assert evidence_rows(edges, raw) == (0, 2)
    for failed in (("face_pattern",), ("second_carrier", "yaw_uncertainty"), ("pnp_agreement",), ("face_width",),
                   ("edges", "edge_agreement"), ()):
        r = DetectionResult(ResultCode.LOW_CONFIDENCE, uncertainty=sigma, failed_checks=failed)
        assert evidence_rows(r, raw) is None, failed
    for code in (ResultCode.NO_CARRIER, ResultCode.OUT_OF_RANGE):
        assert evidence_rows(DetectionResult(code, uncertainty=sigma, failed_checks=("envelope",)), raw) is None
    assert evidence_rows(only_yaw, None) is None
    assert evidence_rows(only_yaw, Pose(math.nan, 0.0, 0.0)) is None


def test_frames_that_are_no_evidence_pass_through_and_a_new_request_starts_a_new_track(catalogue):
    rng = np.random.default_rng(7)
    code = catalogue.by_name("euro_pallet").code
    truth = Pose(2000.0, 0.0, 0.0)
    sigma = Pose(1.0, 2.0, 0.2)
    tracker = _tracker(catalogue)
    request = DetectionRequest(code, truth, 5, True)
    for k in range(5):
        f = tracker.update(request, k / FPS, *_frame(rng, truth, sigma))
    assert f.fused_valid
    pattern = DetectionResult(ResultCode.LOW_CONFIDENCE, uncertainty=sigma, failed_checks=("face_pattern",))
    passed = tracker.update(request, 5 / FPS, pattern, truth)
    assert passed.result is pattern and passed.event == "" and not passed.result.valid
    # a frame without the offset (side edges not found) keeps the track, but cannot start one
    edges = DetectionResult(ResultCode.LOW_CONFIDENCE, uncertainty=sigma, failed_checks=("edges",))
    assert tracker.update(request, 6 / FPS, edges, truth).event == "fused"
    other = DetectionRequest(code, truth, 6, True)
    assert tracker.update(other, 7 / FPS, edges, truth).event == ""
    assert tracker.update(other, 8 / FPS, *_frame(rng, truth, sigma)).event == "started"


def test_a_track_without_evidence_for_longer_than_the_gap_starts_again(catalogue):
    rng = np.random.default_rng(8)
    code = catalogue.by_name("euro_pallet").code
    truth = Pose(2000.0, 0.0, 0.0)
    sigma = Pose(1.0, 2.0, 0.2)
    tracker = _tracker(catalogue, max_gap_ms=500.0)
    request = DetectionRequest(code, truth, 9, True)
    for k in range(5):
        tracker.update(request, k / FPS, *_frame(rng, truth, sigma))
    assert tracker.update(request, 4 / FPS + 0.45, *_frame(rng, truth, sigma)).event == "fused"
    assert tracker.update(request, 4 / FPS + 1.0, *_frame(rng, truth, sigma)).event == "started"


def test_a_fused_pose_outside_the_envelope_is_not_valid(catalogue):
    rng = np.random.default_rng(9)
    code = catalogue.by_name("euro_pallet").code
    truth = Pose(2000.0, 0.0, 0.0)
    sigma = Pose(1.0, 2.0, 0.2)
    tracker = _tracker(catalogue)
    far_off = DetectionRequest(code, Pose(2300.0, 0.0, 0.0), 10, True)  # 300 mm > the 200 mm envelope
    for k in range(8):
        f = tracker.update(far_off, k / FPS, *_frame(rng, truth, sigma))
    assert f.frames == 8 and not f.result.valid


def test_a_vehicle_braking_hard_keeps_its_track(catalogue):
    """1.5 m/s^2 from 0.6 m/s to a stand: far beyond the motion noise, within the manoeuvre retry."""
    rng = np.random.default_rng(10)
    code = catalogue.by_name("euro_pallet").code
    sigma = Pose(1.0, 2.0, 0.3)
    tracker = _tracker(catalogue)
    x, v = 2500.0, 600.0
    events = []
    for k in range(45):
        truth = Pose(x, 20.0, 1.0)
        events.append(tracker.update(DetectionRequest(code, truth, 11, True), k / FPS,
                                     *_frame(rng, truth, sigma, ResultCode.OK)).event)
        a = -1500.0 if 15 <= k < 21 else 0.0
        x -= v / FPS + a / (2 * FPS * FPS)
        v = max(0.0, v + a / FPS)
    assert v == 0.0 and tracker.resets == 0 and "rejected" not in events


def test_frames_are_weighed_by_their_random_part_not_by_the_cameras_shared_error(catalogue):
    """Near, a frame's depth sigma is mostly the camera's systematic part (the same in every frame, added
    back after fusion), the frame-to-frame part a tenth of it. Weighed by the whole sigma, the filter
    trusts its motion model over the frames and lags a vehicle that brakes; weighed by the random part
    it follows the frames to within their noise."""
    rng = np.random.default_rng(12)
    code = catalogue.by_name("euro_pallet").code
    random_sd, camera_sd = Pose(0.3, 1.0, 0.05), Pose(2.5, 0.25, 0.01)
    total = Pose(*(math.hypot(getattr(random_sd, e), getattr(camera_sd, e)) for e in ("depth_mm", "offset_mm",
                                                                                       "yaw_deg")))
    tracker = _tracker(catalogue)
    x, v = 1500.0, 500.0
    errors = []
    for k in range(40):
        truth = Pose(x, 10.0, 0.5)
        raw = Pose(x + rng.normal(0, random_sd.depth_mm), 10.0 + rng.normal(0, random_sd.offset_mm),
                   0.5 + rng.normal(0, random_sd.yaw_deg))
        result = DetectionResult(ResultCode.OK, raw, uncertainty=total, camera_uncertainty=camera_sd)
        fused = tracker.update(DetectionRequest(code, truth, 12, True), k / FPS, result, raw)
        if k >= 10:
            errors.append(abs(fused.pose.depth_mm - x))
            assert fused.sigma.depth_mm >= camera_sd.depth_mm  # the shared part is reported, not averaged away
        a = -400.0 if 20 <= k < 30 else 0.0  # braking within the motion model's few sigmas
        x -= v / FPS + a / (2 * FPS * FPS)
        v += a / FPS
    assert tracker.resets == 0
    # weighed by the whole sigma: mean 1.7 mm, max 4.8 mm behind (measured with the earlier tracker)
    assert np.mean(errors) < random_sd.depth_mm and max(errors) < 4 * random_sd.depth_mm, errors


def test_a_frames_student_t_tails_widen_its_weight_as_its_own_check_does(catalogue):
    """The single-frame yaw check asks for more than 3 sigmas where the plane rests on few noise clusters;
    the tracker weighs such a frame with its random sigma widened by the same factor."""
    from types import SimpleNamespace

    from appliance.pose.checks import yaw_multiplier
    from appliance.tracking.path import tail_factors

    fit = SimpleNamespace(n_clusters=12, slope_dof=4)
    tails = tail_factors(SimpleNamespace(plane=SimpleNamespace(fit=fit, visible_inlier_share=1.0)), 3.0)
    assert tails.yaw_deg == pytest.approx(yaw_multiplier(fit, 3.0) / 3.0) and tails.yaw_deg > 1.2
    assert tails.depth_mm >= 1.0 and tails.offset_mm == 1.0
    assert tail_factors(SimpleNamespace(plane=None), 3.0) is None
    # a face with a fifth of its points outside the inlier band: the check widens by 1.51, so does the weight
    cut = tail_factors(SimpleNamespace(plane=SimpleNamespace(fit=fit, visible_inlier_share=0.8)), 3.0)
    assert cut.yaw_deg == pytest.approx(tails.yaw_deg * 1.51, rel=0.01)
    assert cut.depth_mm == pytest.approx(tails.depth_mm * 1.51, rel=0.01)

    code = catalogue.by_name("euro_pallet").code
    truth = Pose(2200.0, 0.0, 2.0)
    request = DetectionRequest(code, truth, 13, True)
    sigmas = []
    for widen in (None, Pose(1.0, 1.0, 1.5)):
        rng = np.random.default_rng(14)
        tracker = _tracker(catalogue, max_effective_frames=1000)
        for k in range(20):
            last = tracker.update(request, k / FPS, *_frame(rng, truth, Pose(2.0, 3.0, 0.6)), widen)
        sigmas.append(last.sigma.yaw_deg)
    assert sigmas[1] / sigmas[0] == pytest.approx(1.5, rel=0.1)
