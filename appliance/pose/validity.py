"""Validity: a pose is VALID only when every check passes.

A wrong pose flagged valid drives forks into a pallet; a refused one costs a retry. So
each piece of evidence the estimator gathered must independently agree
(``appliance.pose.checks``, one function per condition):

- the detector saw a carrier, confidently, as a sane quadrilateral;
- the depth shows a face plane there (coverage, inliers, residual), with both side edges;
- the face measures the catalogue's width and height in 3D and stands on the floor;
- the independent estimates agree (plane + edges vs. landmark PnP vs. reference regions), and PnP and
  regions do not both put the yaw out of tolerance on one side of the plane's;
- the uncertainty of every pose element fits inside its tolerance several times over;
- no second carrier beside it is as plausible an answer to the request;
- the pose lies inside the placement envelope around the expected pose (else OUT_OF_RANGE).

When the depth shows no face at the landmarks at all the answer is NO_CARRIER;
any other failed check gives LOW_CONFIDENCE. ``detail`` names every failed check.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from appliance.domain import Landmarks, Pose, ResultCode
from appliance.pose.checks import CHECKS, Case, Failure, confidences, tolerance_of
from appliance.pose.evidence import Evidence
from appliance.pose.settings import ValiditySettings

# The depth shows no face at all (NO_CARRIER rather than LOW_CONFIDENCE) when fewer than this share
# of validity.min_inlier_share of the visible face lies on the plane.
NO_FACE_INLIER_FRACTION = 0.5


class EnvelopeLike(Protocol):
    """How far the found pose may lie from the expected one (``appliance.config.EnvelopeSettings``)."""

    depth_mm: float
    offset_mm: float
    yaw_deg: float


@dataclass(frozen=True, slots=True)
class Envelope:
    """Default placement envelope (the use case: +-20 cm, +-10 degrees)."""

    depth_mm: float = 200.0
    offset_mm: float = 200.0
    yaw_deg: float = 10.0


@dataclass(frozen=True, slots=True)
class Verdict:
    code: ResultCode
    confidence: float
    detail: str
    failed: tuple[str, ...] = ()


def within_envelope(found: Pose, expected: Pose, envelope: EnvelopeLike) -> bool:
    d = found.minus(expected)
    return abs(d.depth_mm) <= envelope.depth_mm and abs(d.offset_mm) <= envelope.offset_mm \
        and abs(d.yaw_deg) <= envelope.yaw_deg


def judge(evidence: Evidence, landmarks: Landmarks, expected: Pose, v: ValiditySettings,
          envelope: EnvelopeLike) -> Verdict:
    """The verdict on the estimator's evidence from ``landmarks`` for a request expecting ``expected``:
    the first gate that refuses, else every check of ``CHECKS`` run and combined, else the envelope."""
    conf = confidences(landmarks)
    mean_conf = sum(conf) / len(conf) if conf else 0.0
    refused = detector_saw_no_carrier(conf, mean_conf, v) or no_pose(evidence)
    if refused is not None:
        return refused
    case = Case(evidence, landmarks, expected)
    failed = [f for f in (check(case, v) for check in CHECKS) if f is not None]
    confidence = _confidence(evidence.sigma, tolerance_of(evidence, evidence.pose.depth_mm), mean_conf)
    if failed:
        code = ResultCode.NO_CARRIER if shows_no_face(evidence, failed, v) else ResultCode.LOW_CONFIDENCE
        return Verdict(code, confidence, "; ".join(f.why for f in failed), tuple(f.name for f in failed))
    if not within_envelope(evidence.pose, expected, envelope):
        d = evidence.pose.minus(expected)
        return Verdict(ResultCode.OUT_OF_RANGE, confidence,
                       f"carrier found {d.depth_mm:+.0f} mm, {d.offset_mm:+.0f} mm, {d.yaw_deg:+.1f} deg from the "
                       f"expected pose (envelope ±{envelope.depth_mm:g} mm, ±{envelope.offset_mm:g} mm, "
                       f"±{envelope.yaw_deg:g} deg)", ("envelope",))
    return Verdict(ResultCode.OK, confidence, "")


def detector_saw_no_carrier(conf: list[float], mean_conf: float, v: ValiditySettings) -> Verdict | None:
    """NO_CARRIER when the detector's mean confidence is below ``no_carrier_confidence`` (or not a number)."""
    if not all(math.isfinite(c) for c in conf) or mean_conf < v.no_carrier_confidence:
        return Verdict(ResultCode.NO_CARRIER, 0.0, f"detector saw no carrier (landmark confidence {mean_conf:.2f})",
                       ("landmark_confidence",))
    return None


def no_pose(evidence: Evidence) -> Verdict | None:
    """The estimator found no pose: NO_CARRIER where the depth shows no face there, else LOW_CONFIDENCE."""
    if evidence.pose is not None:
        return None
    failure = evidence.failure
    code = ResultCode.NO_CARRIER if failure is not None and failure.no_face else ResultCode.LOW_CONFIDENCE
    return Verdict(code, 0.0, failure.value if failure is not None else "no pose", ("pose",))


def shows_no_face(evidence: Evidence, failed: list[Failure], v: ValiditySettings) -> bool:
    """Failed checks that mean nothing of the requested type is there (NO_CARRIER): hardly any of the face on
    the plane, no side edge at all, or corners whose PnP pose and width both contradict the depth."""
    names = {f.name for f in failed}
    return (evidence.plane.visible_inlier_share < NO_FACE_INLIER_FRACTION * v.min_inlier_share
            or not evidence.edges.found or ("pnp_agreement" in names and "face_width" in names))


def _confidence(sigma: Pose, tol: tuple[float, float, float], landmark_conf: float) -> float:
    """Probability that every element is within tolerance under the Gaussian uncertainty, times the detector's."""
    p = 1.0
    for sd, t in zip((sigma.depth_mm, sigma.offset_mm, sigma.yaw_deg), tol):
        p *= math.erf(t / (max(sd, 1e-9) * math.sqrt(2.0))) if math.isfinite(sd) else 0.0
    return float(max(0.0, min(1.0, p * landmark_conf)))
