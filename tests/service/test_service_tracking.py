"""Continuous requests through the service with the tracker on (and off): real Modbus, real camera, real pose."""

from __future__ import annotations

import asyncio

import pytest
from service_parts import ground_truth_pipeline, make_config, running_service, small_synthetic_camera

from appliance.catalogue import load_catalogue


@pytest.mark.parametrize("tracking", [True, False])
async def test_continuous_updates_are_fused_by_the_tracker_and_stay_true(tracking):
    base = make_config()
    config = base.model_copy(update={"tracking": base.tracking.model_copy(update={"enabled": tracking})})
    camera = small_synthetic_camera(fps=5.0)
    pipeline = ground_truth_pipeline(config, camera)  # real pose and validity, the camera's true corners
    seen = []
    holder = {}

    def observe(request, result, frame, arrived):
        if frame is not None and request.continuous:
            path = holder["service"].requests.continuous
            # the camera keeps the truth of recent frames only: look it up now
            seen.append((result, camera.ground_truth_for(frame.frame_number), None if path is None else path.last))

    async with running_service(camera=camera, pipeline=pipeline, config=config, observer=observe) as (service, plc, _):
        holder["service"] = service
        assert (service.requests.continuous is not None) is tracking
        gt = camera.ground_truth_for(service.hub.latest.frame_number)
        code = load_catalogue().by_name(gt.request.carrier_type).code
        await plc.request(code, gt.request.expected, continuous=True)
        for _ in range(400):
            await plc.beat()
            await asyncio.sleep(0.05)
            if len(seen) >= 6:
                break
        await plc.clear()
    assert len(seen) >= 6
    for result, gt, _ in seen:
        assert ("tracking" in result.stage_ms) is tracking
        assert result.frame_age_ms > 0
        if result.valid:  # a wrong VALID pose is the one thing not allowed
            true = gt.true_pose()
            err = result.pose.minus(true)
            assert abs(err.depth_mm) <= 0.01 * true.depth_mm and abs(err.offset_mm) <= 0.01 * true.depth_mm
            assert abs(err.yaw_deg) <= 1.0
    if tracking:
        events = [f.event for _, _, f in seen]
        assert "fused" in events, events
        assert any(f.fused_valid for _, _, f in seen), events


async def test_a_single_request_with_frames_per_request_looks_at_the_next_frames():
    base = make_config()
    # three frames and three pipeline runs: more than the default 500 ms on a loaded test machine
    handshake = base.plc.handshake.model_copy(update={"request_timeout_ms": 10000})
    config = base.model_copy(update={"pipeline": base.pipeline.model_copy(update={"frames_per_request": 3}),
                                     "plc": base.plc.model_copy(update={"handshake": handshake})})
    camera = small_synthetic_camera(fps=10.0)
    pipeline = ground_truth_pipeline(config, camera)
    traced = []
    inner = pipeline.process_traced

    def counting(frame, request, *args):
        traced.append((request.request_id, frame.frame_number))
        return inner(frame, request, *args)

    pipeline.process_traced = counting
    answered = []

    def observe(request, result, frame, arrived):
        if frame is not None:
            answered.append((result, frame.frame_number, camera.ground_truth_for(frame.frame_number)))

    async with running_service(camera=camera, pipeline=pipeline, config=config, observer=observe) as (service, plc, _):
        assert service.requests.standing is not None and service.requests.standing.frames == 3
        gt = camera.ground_truth_for(service.hub.latest.frame_number)
        code = load_catalogue().by_name(gt.request.carrier_type).code
        block = await plc.single_shot(code, gt.request.expected)
    result, frame_number, frame_gt = answered[-1]
    looked_at = [n for rid, n in traced if rid == block.response_id]  # not the warm-up's runs
    # the first frame after the request and the next ones, up to three, until one moved beyond noise
    assert 2 <= len(looked_at) <= 3 and looked_at == list(range(looked_at[0], looked_at[0] + len(looked_at)))
    assert frame_number == looked_at[-1]  # answered from (and aged by) the newest frame used
    assert block.frame_age_ms >= 0 and block.result_code == int(result.code)
    if result.valid:
        err = result.pose.minus(frame_gt.true_pose())
        assert abs(err.depth_mm) <= 0.01 * frame_gt.true_pose().depth_mm and abs(err.yaw_deg) <= 1.0
