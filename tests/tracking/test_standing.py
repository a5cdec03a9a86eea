"""Multi-frame single requests: the next frames fused while they show the vehicle standing still."""

from __future__ import annotations

import numpy as np
import pytest

from appliance.catalogue import load_catalogue
from appliance.domain import DetectionRequest, DetectionResult, Pose, ResultCode, RGBDFrame
from appliance.geometry import CameraIntrinsics
from appliance.pose.validity import Envelope
from appliance.tracking.settings import TrackingSettings
from appliance.tracking.standing import StandingFusion

INTR = CameraIntrinsics(fx=40.0, fy=40.0, cx=8.0, cy=6.0, width=16, height=12)


def _frame(k: int) -> RGBDFrame:
    return RGBDFrame(np.zeros((12, 16, 3), np.uint8), np.zeros((12, 16), np.uint16), INTR, 1.0, k / 30.0, k)


class _Camera:
    """Frames 1, 2, ... after the first, each showing the carrier at ``truth(k)`` with noise."""

    def __init__(self, truth, sigma: Pose, seed: int = 0) -> None:
        self.truth, self.sigma, self.rng = truth, sigma, np.random.default_rng(seed)
        self.processed: list[int] = []
        self.tails: Pose | None = None  # how much wider than one sigma each frame's own checks take it

    def observe(self, k: int) -> tuple[DetectionResult, Pose]:
        t, s = self.truth(k), self.sigma
        raw = Pose(t.depth_mm + self.rng.normal(0, s.depth_mm), t.offset_mm + self.rng.normal(0, s.offset_mm),
                   t.yaw_deg + self.rng.normal(0, s.yaw_deg))
        return DetectionResult(ResultCode.LOW_CONFIDENCE, uncertainty=s, failed_checks=("yaw_uncertainty",)), raw

    async def next_frame(self, prev: RGBDFrame) -> RGBDFrame:
        return _frame(prev.frame_number + 1)

    async def process(self, frame: RGBDFrame, hint) -> tuple[DetectionResult, Pose, Pose | None]:
        self.processed.append(frame.frame_number)
        return (*self.observe(frame.frame_number), self.tails)


@pytest.fixture(scope="module")
def fusion_for():
    catalogue = load_catalogue()
    return lambda n: StandingFusion(TrackingSettings(), catalogue, Envelope(), n), catalogue.by_name("klt_6280").code


async def test_frames_of_a_standing_vehicle_fuse_into_a_valid_answer(fusion_for):
    make, code = fusion_for
    truth = Pose(2600.0, 30.0, 2.0)
    camera = _Camera(lambda k: truth, Pose(2.0, 3.0, 0.5))  # 3 x 0.5 deg > 1 deg: no frame valid alone
    request = DetectionRequest(code, truth, 1)
    first, raw = camera.observe(0)
    answer = await make(5).answer(request, _frame(0), first, raw, camera.next_frame, camera.process)
    assert camera.processed == [1, 2, 3, 4] and answer.frames == 5 and answer.frame.frame_number == 4
    assert answer.fused_valid and answer.result.valid and not answer.moved
    err = answer.result.pose.minus(truth)
    assert abs(err.yaw_deg) < 1.0 and abs(err.depth_mm) < 26.0


async def test_a_moving_vehicle_is_answered_from_its_newest_frame_alone(fusion_for):
    make, code = fusion_for
    camera = _Camera(lambda k: Pose(2600.0 - 15.0 * k, 30.0, 2.0), Pose(1.0, 2.0, 0.5))  # 0.45 m/s
    request = DetectionRequest(code, Pose(2600.0, 30.0, 2.0), 2)
    first, raw = camera.observe(0)
    answer = await make(5).answer(request, _frame(0), first, raw, camera.next_frame, camera.process)
    assert answer.moved and not answer.fused_valid and not answer.result.valid
    assert answer.frames < 5 and answer.frame.frame_number == answer.frames - 1
    assert answer.result.failed_checks == ("yaw_uncertainty",)  # the newest frame's own verdict


async def test_no_next_frame_answers_from_the_frames_on_hand(fusion_for):
    make, code = fusion_for
    truth = Pose(1500.0, 0.0, 0.0)
    camera = _Camera(lambda k: truth, Pose(1.0, 2.0, 0.5))

    async def none(prev):
        return None

    first, raw = camera.observe(0)
    answer = await make(3).answer(DetectionRequest(code, truth, 3), _frame(0), first, raw, none, camera.process)
    assert answer.frames == 1 and answer.result is first and camera.processed == []


async def test_frames_are_fused_as_widely_as_their_own_checks_judge_them(fusion_for):
    # The standing fusion, like the continuous path, weighs a frame with its Student-t widened sigma: frames
    # whose own checks widen the yaw threefold cannot fuse into the valid answer that unwidened ones give.
    make, code = fusion_for
    truth = Pose(2600.0, 30.0, 2.0)
    request = DetectionRequest(code, truth, 4)
    for tails, valid in ((None, True), (Pose(1.0, 1.0, 3.0), False)):
        camera = _Camera(lambda k: truth, Pose(2.0, 3.0, 0.5))
        camera.tails = tails
        first, raw = camera.observe(0)
        answer = await make(5).answer(request, _frame(0), first, raw, camera.next_frame, camera.process, tails)
        assert answer.frames == 5 and answer.fused_valid is valid and answer.result.valid is valid
