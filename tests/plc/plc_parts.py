"""Parts shared by the PLC tests (import: plc_parts): free loopback ports, a pipeline stub."""

from __future__ import annotations

import socket

from appliance.domain import DetectionRequest, DetectionResult, Pose, ResultCode


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stub_pose(expected: Pose) -> Pose:
    """What the stub 'finds': a function of the request, so mismatched answers show."""
    return Pose(expected.depth_mm + 12.5, expected.offset_mm - 3.25, expected.yaw_deg + 0.5)


async def stub_detect(request: DetectionRequest, arrived_s: float) -> DetectionResult:
    return DetectionResult(ResultCode.OK, stub_pose(request.expected), confidence=0.875,
                           processing_ms=1.5, frame_age_ms=4.0)
