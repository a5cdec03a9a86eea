"""Pacing of the replaying sources: frames at their stream spacing, the next one read shortly before it is due."""

import time

from plugins.cameras._common import Pacer


def test_wait_spaces_frames_by_their_interval():
    pacer = Pacer()
    far = time.monotonic() + 5.0
    assert pacer.wait(0.02, far)
    t0 = time.monotonic()
    assert pacer.wait(0.02, far)
    assert 0.018 <= time.monotonic() - t0 < 0.2


def test_wait_gives_up_at_the_deadline_and_keeps_the_frame_due():
    pacer = Pacer()
    pacer.wait(0.0, time.monotonic() + 1.0)
    assert not pacer.wait(0.5, time.monotonic() + 0.01)
    t0 = time.monotonic()
    assert pacer.wait(0.5, time.monotonic() + 5.0)  # the same frame, still due 0.5 s after the last
    assert 0.3 < time.monotonic() - t0 < 0.6


def test_sleep_until_near_due_wakes_the_lead_before_the_frame_is_due():
    pacer = Pacer()
    pacer.sleep_until_near_due(0.1, 0.03, time.monotonic() + 1.0)  # nothing delivered yet: no wait
    pacer.wait(0.0, time.monotonic() + 1.0)
    t0 = time.monotonic()
    pacer.sleep_until_near_due(0.1, 0.03, t0 + 1.0)
    woke = time.monotonic() - t0
    assert 0.065 <= woke < 0.1
    pacer.wait(0.1, t0 + 1.0)
    assert time.monotonic() - t0 >= 0.098


def test_sleep_until_near_due_stops_at_the_deadline():
    pacer = Pacer()
    pacer.wait(0.0, time.monotonic() + 1.0)
    t0 = time.monotonic()
    pacer.sleep_until_near_due(2.0, 0.0, t0 + 0.05)
    assert time.monotonic() - t0 < 0.5


def test_a_frame_already_due_is_delivered_though_rendering_it_overran_the_deadline():
    # A synthetic or replayed source renders or reads the frame before it paces it; on a loaded
    # machine that work may outlast the caller's deadline. The frame is then late, not missing:
    # reporting "not due" would fault a camera that is only slow.
    pacer = Pacer()
    pacer.wait(0.0, time.monotonic() + 1.0)
    deadline = time.monotonic() + 0.01
    time.sleep(0.05)  # the source's own work for the next frame
    assert pacer.wait(0.02, deadline)
    t0 = time.monotonic()
    assert not pacer.wait(0.5, t0 + 0.01)  # the next one is not due before its deadline: that is a timeout
    assert time.monotonic() - t0 < 0.2
