"""The handshake state machine, without any protocol: unit tests of each rule."""

from __future__ import annotations

import math

import pydantic
import pytest

from appliance.domain import DetectionResult, Pose, ResultCode
from appliance.plc.handshake import Actions, Handshake, HandshakeSettings, WorkingRange
from appliance.plc.link import ControlBits, RequestBlock, StatusBits
from appliance.plc.sim import block_violations

REQ = ControlBits.REQUEST
CONT = ControlBits.REQUEST | ControlBits.CONTINUOUS
OK_POSE = Pose(1512.5, -3.25, 0.5)


def request(rid: int, control: int = REQ, *, carrier_type: int = 1, depth: float = 1500.0,
            offset: float = 0.0, yaw: float = 0.0, hb: int = 0) -> RequestBlock:
    return RequestBlock(control=control, request_id=rid, carrier_type=carrier_type, expected_depth=depth,
                        expected_offset=offset, expected_yaw=yaw, plc_heartbeat=hb)


def ok(pose: Pose = OK_POSE) -> DetectionResult:
    return DetectionResult(ResultCode.OK, pose, confidence=0.9, processing_ms=12.34, frame_age_ms=20.2)


def status(hs: Handshake) -> int:
    return hs.response.status


def has(hs: Handshake, bits: int) -> bool:
    return hs.response.status & bits == bits


def new_hs(**settings) -> Handshake:
    return Handshake(HandshakeSettings(**settings), known_carrier_type=lambda c: c in (1, 2, 3), now=0.0)


def test_single_shot_busy_then_done_with_values_and_clear_keeps_them():
    hs = new_hs()
    assert status(hs) == StatusBits.READY and hs.response.response_id == 0
    a = hs.on_request(request(7), 0.01)
    assert a.start is not None and a.start.request.request_id == 7 and a.start.arrived_s == 0.01
    assert a.write is not None and a.write.status == StatusBits.READY | StatusBits.BUSY
    assert math.isnan(a.write.depth) and a.write.response_id == 0
    a2 = hs.on_result(a.start.token, ok(), 0.05)
    r = a2.write
    assert r is not None and r.status == StatusBits.READY | StatusBits.DONE | StatusBits.VALID
    assert (r.response_id, r.result_code, r.result_seq) == (7, 0, 1)
    assert (r.depth, r.offset, r.yaw, r.confidence) == (1512.5, -3.25, 0.5, 0.9)
    assert (r.processing_ms, r.frame_age_ms) == (123, 20)
    # The PLC holding REQUEST with the same id is not a new request.
    assert not hs.on_request(request(7), 0.06)
    a3 = hs.on_request(request(7, 0), 0.07)
    assert a3.write is not None and a3.write.status == StatusBits.READY | StatusBits.VALID
    assert a3.write.depth == 1512.5 and a3.write.response_id == 7


@pytest.mark.parametrize("block, code", [
    (request(3, depth=math.nan), ResultCode.BAD_REQUEST),
    (request(3, yaw=math.inf), ResultCode.BAD_REQUEST),
    (request(3, depth=100.0), ResultCode.BAD_REQUEST),
    (request(3, offset=5000.0), ResultCode.BAD_REQUEST),
    (request(3, yaw=-60.0), ResultCode.BAD_REQUEST),
    (request(3, carrier_type=99), ResultCode.UNKNOWN_CARRIER_TYPE),
    (request(0), ResultCode.BAD_REQUEST),
    (request(3, CONT, carrier_type=99), ResultCode.UNKNOWN_CARRIER_TYPE),
])
def test_bad_requests_are_answered_at_once(block, code):
    hs = new_hs()
    a = hs.on_request(block, 1.0)
    assert a.start is None
    r = a.write
    assert r is not None and r.result_code == code and r.response_id == block.request_id
    assert r.status == StatusBits.READY | StatusBits.DONE and r.result_seq == 1
    assert not block_violations(r)
    # Continuous or not, a bad request gets no further updates.
    assert not hs.on_tick(1.3).start and hs.response.result_seq == 1


def test_timeout_answers_and_a_late_result_is_ignored():
    hs = new_hs()
    a = hs.on_request(request(1), 0.0)
    token = a.start.token
    assert hs.next_deadline() == pytest.approx(0.1)  # heartbeat first
    assert not hs.on_tick(0.49).cancel
    t = hs.on_tick(0.5)
    assert t.cancel == [token] and t.write.result_code == ResultCode.TIMEOUT
    assert t.write.status == StatusBits.READY | StatusBits.DONE
    assert not hs.on_result(token, ok(), 0.6)  # never answered twice
    assert hs.response.result_seq == 1


def test_early_clear_withdraws_the_request():
    hs = new_hs()
    token = hs.on_request(request(1), 0.0).start.token
    a = hs.on_request(request(1, 0), 0.1)
    assert a.cancel == [token] and a.write.status == StatusBits.READY
    assert a.write.result_seq == 0 and a.write.response_id == 0
    assert not hs.on_result(token, ok(), 0.2)


def test_new_id_while_request_held_replaces_the_old_request():
    hs = new_hs()
    t1 = hs.on_request(request(1), 0.0).start.token
    a = hs.on_request(request(2), 0.1)
    assert a.cancel == [t1] and a.start.request.request_id == 2
    assert not hs.on_result(t1, ok(), 0.15)
    assert hs.on_result(a.start.token, ok(), 0.2).write.response_id == 2


def test_same_id_after_a_clear_is_answered_again():
    hs = new_hs()
    hs.on_result(hs.on_request(request(5), 0.0).start.token, ok(), 0.01)
    hs.on_request(request(5, 0), 0.02)
    a = hs.on_request(request(5), 0.03)
    assert a.start is not None
    assert hs.on_result(a.start.token, ok(), 0.04).write.result_seq == 2


def test_request_already_set_when_the_appliance_starts_is_answered():
    hs = new_hs()
    assert hs.on_request(request(9), 0.0).start is not None


def test_continuous_results_count_up_and_keep_done():
    hs = new_hs()
    job = hs.on_request(request(4, CONT), 0.0).start
    seqs = []
    for i in range(5):
        a = hs.on_result(job.token, ok(Pose(1500 + i, 0, 0)), 0.01 * (i + 1))
        assert a.write.status & StatusBits.DONE and a.write.response_id == 4
        seqs.append(a.write.result_seq)
        job = a.start
        assert job is not None and job.arrived_s == pytest.approx(0.01 * (i + 1))
    assert seqs == [1, 2, 3, 4, 5]
    # An error result in continuous mode is a result too, and the loop goes on.
    a = hs.on_result(job.token, DetectionResult(ResultCode.NO_CARRIER), 0.1)
    assert a.write.result_code == ResultCode.NO_CARRIER and not a.write.status & StatusBits.VALID
    assert a.start is not None
    # Clearing CONTINUOUS (REQUEST held) lets the running detection finish and stops updates.
    hs.on_request(request(4, REQ), 0.11)
    assert hs.on_result(a.start.token, ok(), 0.12).start is None


def test_continuous_follows_the_expected_pose_the_plc_updates():
    hs = new_hs()
    job = hs.on_request(request(4, CONT, depth=3000.0), 0.0).start
    assert job.request.expected.depth_mm == 3000.0
    # The vehicle drives on; the PLC updates the expected pose under the same id.
    assert not hs.on_request(request(4, CONT, depth=2500.0, offset=20.0), 0.005).start
    nxt = hs.on_result(job.token, ok(), 0.01).start
    assert nxt.request.expected == Pose(2500.0, 20.0, 0.0) and nxt.request.request_id == 4
    # An unusable update ends the request with its code; the detection in flight is cancelled.
    a = hs.on_request(request(4, CONT, depth=math.nan), 0.015)
    assert a.write.result_code == ResultCode.BAD_REQUEST and a.cancel == [nxt.token]
    assert not a.write.status & StatusBits.VALID and a.start is None
    assert not hs.on_result(nxt.token, ok(), 0.02)


def test_single_shot_ignores_expected_pose_changes_while_busy():
    hs = new_hs()
    job = hs.on_request(request(5, depth=1500.0), 0.0).start
    assert not hs.on_request(request(5, depth=math.nan), 0.005)
    a = hs.on_result(job.token, ok(), 0.01)
    assert a.write.result_code == ResultCode.OK and a.write.status & StatusBits.VALID


def test_continuous_timeout_answers_and_retries():
    hs = new_hs()
    job = hs.on_request(request(4, CONT, hb=1), 0.0).start
    a = hs.on_tick(0.5)
    assert a.write.result_code == ResultCode.TIMEOUT and a.cancel == [job.token]
    assert a.start is not None and a.start.token != job.token


def test_watchdog_stops_continuous_request_and_fault_clears_with_request():
    hs = new_hs()
    job = hs.on_request(request(4, CONT, hb=1), 0.0).start
    t = 0.0
    hb = 1
    while t < 3.0:  # the PLC heartbeat keeps changing: no watchdog
        t += 0.1
        hb += 1
        hs.on_request(request(4, CONT, hb=hb), t)
        a = hs.on_result(job.token, ok(), t)
        job = a.start
        assert not hs.response.status & StatusBits.FAULT
    frozen_at = t
    a = Actions()
    while not a.write or a.write.result_code != ResultCode.PLC_WATCHDOG:
        t += 0.05
        a = hs.on_tick(t)
        if a.start:
            job = a.start
        assert t < frozen_at + 2.2
    assert t >= frozen_at + 2.0
    r = a.write
    assert r.status == StatusBits.READY | StatusBits.DONE | StatusBits.FAULT and math.isnan(r.depth)
    assert a.cancel == [job.token] and a.start is None
    assert hs.job is None
    hs.on_request(request(4, CONT, hb=hb + 1), t + 0.1)  # heartbeat back, REQUEST still set
    assert hs.response.status & StatusBits.FAULT and hs.job is None
    hs.on_request(request(4, 0, hb=hb + 1), t + 0.2)
    assert not hs.response.status & StatusBits.FAULT


def test_no_watchdog_for_single_shot():
    hs = new_hs(request_timeout_ms=10_000)
    hs.on_request(request(1, REQ, hb=1), 0.0)
    for i in range(1, 60):
        hs.on_tick(i * 0.1)
    assert not hs.response.status & StatusBits.FAULT
    assert hs.job is not None


def test_heartbeat_every_period_without_catching_up():
    hs = new_hs()
    beats = []
    for i in range(1, 11):
        a = hs.on_tick(i * 0.1)
        beats.append(a.write.heartbeat if a.write else None)
    assert beats == list(range(1, 11))
    a = hs.on_tick(5.0)  # the loop stalled 3.9 s: one beat, not 39
    assert a.write.heartbeat == 11
    assert hs.next_deadline() == pytest.approx(5.1)


def test_heartbeat_wraps():
    hs = new_hs()
    hs._heartbeat = 0xFFFF
    assert hs.on_tick(0.1).write.heartbeat == 0


def test_not_ready_clears_ready_fails_requests_at_once_and_recovers():
    hs = new_hs()
    job = hs.on_request(request(1), 0.0).start
    a = hs.set_health(ResultCode.CAMERA_FAULT, 0.1)
    assert a.cancel == [job.token] and a.write.result_code == ResultCode.CAMERA_FAULT
    assert a.write.status == StatusBits.DONE | StatusBits.FAULT  # READY clear
    hs.on_request(request(1, 0), 0.2)
    assert hs.response.status == StatusBits.FAULT  # cause not gone
    b = hs.on_request(request(2), 0.3)
    assert b.start is None and b.write.result_code == ResultCode.CAMERA_FAULT and b.write.response_id == 2
    assert hs.set_health(None, 0.4).write.status == StatusBits.DONE | StatusBits.FAULT | StatusBits.READY
    hs.on_request(request(2, 0), 0.5)
    assert hs.response.status == StatusBits.READY
    assert hs.on_request(request(3), 0.6).start is not None


def test_ok_without_a_pose_is_an_internal_error():
    hs = new_hs()
    job = hs.on_request(request(1), 0.0).start
    r = hs.on_result(job.token, DetectionResult(ResultCode.OK, None, 0.9), 0.1).write
    assert r.result_code == ResultCode.INTERNAL_ERROR and not r.status & StatusBits.VALID
    assert not block_violations(r)
    job = hs.on_request(request(2), 0.2).start
    r = hs.on_result(job.token, DetectionResult(ResultCode.OK, Pose(math.nan, 0, 0), 0.9), 0.3).write
    assert r.result_code == ResultCode.INTERNAL_ERROR and math.isnan(r.depth)


def test_invalid_result_hides_the_pose():
    hs = new_hs()
    job = hs.on_request(request(1), 0.0).start
    r = hs.on_result(job.token, DetectionResult(ResultCode.LOW_CONFIDENCE, OK_POSE, 0.3), 0.1).write
    assert r.result_code == ResultCode.LOW_CONFIDENCE
    assert all(math.isnan(v) for v in (r.depth, r.offset, r.yaw, r.confidence))


def test_result_held_while_link_down_is_written_when_back_in_time():
    hs = new_hs()
    job = hs.on_request(request(1), 0.0).start
    hs.set_link(False, 0.05)
    assert not hs.on_result(job.token, ok(), 0.1).write
    a = hs.set_link(True, 0.3)
    assert a.write.status & StatusBits.DONE and a.write.result_code == ResultCode.OK


def test_result_held_past_the_timeout_becomes_timeout():
    hs = new_hs()
    job = hs.on_request(request(1), 0.0).start
    hs.set_link(False, 0.05)
    hs.on_result(job.token, ok(), 0.1)
    hs.on_tick(0.6)
    a = hs.set_link(True, 0.9)
    assert a.write.result_code == ResultCode.TIMEOUT and a.write.result_seq == 1


def test_continuous_pauses_while_link_down_and_resumes():
    hs = new_hs()
    job = hs.on_request(request(4, CONT, hb=1), 0.0).start
    job = hs.on_result(job.token, ok(), 0.01).start
    a = hs.set_link(False, 0.02)
    assert a.cancel == [job.token]
    for t in (0.5, 1.0, 3.0):  # neither timeout nor watchdog while the PLC is out of reach
        assert not hs.on_tick(t).start
    assert not hs.response.status & StatusBits.FAULT
    a = hs.set_link(True, 3.1)
    assert a.start is not None and a.write is not None


def test_shutdown_answers_pending_request_and_clears_ready():
    hs = new_hs()
    hs.on_request(request(1), 0.0)
    r = hs.shutdown(0.1)
    assert r.result_code == ResultCode.INTERNAL_ERROR and r.response_id == 1
    assert not r.status & (StatusBits.READY | StatusBits.BUSY)


def test_working_range_answers_bad_request():
    hs = Handshake(HandshakeSettings(), working_range=WorkingRange(min_depth_mm=800, max_depth_mm=3000), now=0.0)
    a = hs.on_request(request(3, depth=3100.0), 0.0)
    assert a.write.result_code == ResultCode.BAD_REQUEST and a.start is None
    assert hs.on_request(request(4, depth=2900.0), 0.1).start is not None


def test_settings_are_strict_and_documented():
    with pytest.raises(pydantic.ValidationError):
        HandshakeSettings(request_timeout_ms=500, bogus=1)
    with pytest.raises(pydantic.ValidationError):
        WorkingRange(min_depth_mm=2000, max_depth_mm=1000)
    with pytest.raises(pydantic.ValidationError):
        HandshakeSettings(request_timeout_ms=0)
    for model in (HandshakeSettings, WorkingRange):
        assert all(f.description for f in model.model_fields.values()), model
    s = HandshakeSettings()
    assert (s.request_timeout_ms, s.watchdog_ms, s.heartbeat_ms) == (500, 2000, 100)
    with pytest.raises(pydantic.ValidationError):
        s.model_copy(update={}).__class__.model_validate({"watchdog_ms": -1})


def test_answer_whose_write_failed_becomes_timeout_when_the_link_returns_too_late():
    hs = new_hs()
    job = hs.on_request(request(1), 0.0).start
    written = hs.on_result(job.token, ok(), 0.1).write  # the exchange's write of this fails
    assert written.result_seq == 1
    hs.set_link(False, 0.11)
    a = hs.set_link(True, 0.9)
    assert a.write.result_code == ResultCode.TIMEOUT and a.write.result_seq == 1  # replaces, not adds


def test_answer_whose_write_failed_is_rewritten_when_the_link_returns_in_time():
    hs = new_hs()
    job = hs.on_request(request(1), 0.0).start
    hs.on_result(job.token, ok(), 0.1)
    hs.set_link(False, 0.11)
    a = hs.set_link(True, 0.3)
    assert a.write.result_code == ResultCode.OK and a.write.result_seq == 1


def test_a_written_answer_stays_after_a_late_reconnect():
    hs = new_hs()
    job = hs.on_request(request(1), 0.0).start
    hs.on_written(hs.on_result(job.token, ok(), 0.1).write)
    hs.set_link(False, 0.2)
    a = hs.set_link(True, 5.0)
    assert a.write.result_code == ResultCode.OK and a.write.result_seq == 1
