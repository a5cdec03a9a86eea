"""Approach tracking: one continuous request's frames fused into one carrier pose.

``ApproachTracker.update`` takes each frame's own result (the pipeline's, valid or not, with the
pose it computed) and answers with the result to report:

- a frame is *evidence* when the pipeline computed a pose whose only failed checks are about
  its uncertainty (a far or narrow face) or about the lateral offset alone (side edges not
  found or not at the catalogue width): every other check (size, plane, pattern, PnP agreement,
  second carrier, envelope, ...) passed on that very frame. The latter give depth and yaw only;
- evidence is fused when it agrees with the track's prediction (innovation gating, chi-square);
  a frame that does not is refused (its result is not valid) and ``reset_after_rejected`` of
  them in a row end the track, which starts again from the latest frame: the carrier was bumped,
  the detector took another carrier, the vehicle turned sharply;
- the fused pose is reported VALID when the track holds ``min_frames`` frames, the newest frame
  is one of them (so ``frame_age_ms`` stays that frame's age), its uncertainty fits the
  tolerances and it lies in the request's envelope. The uncertainty is the filter's, scaled up
  where the frames disagree more than their own uncertainties say (normalised innovations), and
  never below the best recent frame's over the square root of ``max_effective_frames``.

A frame that is no evidence is answered with its own result, and a single frame that is valid by
itself stays valid while the track is too young to be.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from appliance.catalogue import Catalogue
from appliance.domain import DetectionRequest, DetectionResult, Pose, ResultCode
from appliance.tracking.kalman import FULL, NO_OFFSET, CarrierFilter, MotionNoise, measurement
from appliance.tracking.settings import TrackingSettings

log = logging.getLogger(__name__)

# Checks that a frame may fail and still be fused: its pose is right within its own uncertainty.
UNCERTAINTY_CHECKS = frozenset({"depth_uncertainty", "offset_uncertainty", "yaw_uncertainty"})
# A side edge not found: the plane (depth, yaw) of such a frame is still evidence. Not so an edge found
# at the wrong place (face_width, edge_agreement): the face region, and the yaw with it, may be off too.
LATERAL_CHECKS = frozenset({"edges"})
TRACK_CHECK = "track_consistency"
DEFAULT_TOLERANCE = (1.0, 1.0, 1.0)  # depth %, offset %, yaw deg (the catalogue's default)
# Normalised innovations of this many recent frames tell whether the frames' uncertainties are honest.
CONSISTENCY_WINDOW = 15
ELEMENTS = ("depth_mm", "offset_mm", "yaw_deg")
# A frame outside the gate is tried once more against a prediction with this many times the motion
# noise (braking, steering): a manoeuvre spreads over frames, a bump or another carrier jumps at once.
MANOEUVRE_NOISE_SCALE = 15.0
# A refused frame counts in the consistency window with at most this many times the gate.
REFUSED_NIS_CAP = 2.0
# A new track's prior on the vehicle's speed and yaw rate: the top speed is this many sigmas.
TOP_SPEED_SIGMAS = 2.0
# A frame's random part is never taken below this share of its whole sigma (a frame whose sigma is all
# the camera's would otherwise weigh without limit).
RANDOM_SHARE_FLOOR = 0.05
# A frame fused without its offset (a side edge not found) understates its own depth and yaw noise: on the
# tuning approaches (seeds 101, 102, 2201) its errors were up to 1.6 (depth) and 2.2 (yaw) times its random
# sigma, RMS, against 0.8-1.1 for frames with both edges. It is weighed with its sigmas widened so.
ONE_EDGE_DEPTH_FACTOR = 1.6
ONE_EDGE_YAW_FACTOR = 2.2


def chi2_quantile(p: float, dof: int) -> float:
    """The chi-square quantile for 2 or 3 degrees of freedom (closed-form CDFs, bisection)."""
    if dof == 2:
        return -2.0 * math.log(1.0 - p)
    if dof != 3:
        raise ValueError(f"chi2_quantile: 2 or 3 degrees of freedom, not {dof}")

    def cdf(x: float) -> float:
        return math.erf(math.sqrt(x / 2.0)) - math.sqrt(2.0 * x / math.pi) * math.exp(-x / 2.0)

    lo, hi = 0.0, 200.0
    for _ in range(80):
        mid = (lo + hi) / 2.0
        lo, hi = (mid, hi) if cdf(mid) < p else (lo, mid)
    return (lo + hi) / 2.0


def random_part(sigma: Pose, camera: Pose | None) -> Pose:
    """The part of a frame's one-sigma that changes from frame to frame: the estimator adds the camera's
    systematic part in quadrature (appliance.pose.estimator), which every frame of a scene shares, so the
    filter must not weigh frames by it nor average it away (``fused_sigma`` adds it back once)."""
    if camera is None:
        return sigma
    return Pose(*(math.sqrt(max(getattr(sigma, e) ** 2 - getattr(camera, e) ** 2,
                                (RANDOM_SHARE_FLOOR * getattr(sigma, e)) ** 2)) for e in ELEMENTS))


def evidence_rows(result: DetectionResult, raw_pose: Pose | None) -> tuple[int, ...] | None:
    """Which pose elements of this frame are evidence to fuse (FULL, NO_OFFSET), or None."""
    if raw_pose is None or result.uncertainty is None or not raw_pose.is_finite() \
            or not result.uncertainty.is_finite():
        return None
    if result.code is ResultCode.OK:
        return FULL
    failed = set(result.failed_checks)
    if result.code is not ResultCode.LOW_CONFIDENCE or not failed:
        return None
    if failed <= UNCERTAINTY_CHECKS:
        return FULL
    if failed <= UNCERTAINTY_CHECKS | LATERAL_CHECKS:
        return NO_OFFSET
    return None


@dataclass(slots=True)
class Fused:
    """What ``update`` decided for one frame: the result to answer with and why."""

    result: DetectionResult          # what the PLC gets
    single: DetectionResult          # the frame's own result
    pose: Pose | None = None         # the track's pose after this frame (valid or not)
    sigma: Pose | None = None
    frames: int = 0                  # frames in the track
    event: str = ""                  # started, fused, rejected, reset, or "" (frame not evidence)
    fused_valid: bool = False        # the result is the fused pose
    raw_pose: Pose | None = None     # the pose the pipeline computed on this frame, valid or not


@dataclass(slots=True)
class _Track:
    filter: CarrierFilter
    last_t_s: float
    sigmas: dict[str, deque]  # per element, the recent frames' own random one-sigma (correlated-noise floor)
    nis: deque                # (Mahalanobis^2, degrees of freedom) of recent fused frames
    rejected: int = 0
    camera: Pose | None = None  # the newest fused frame's camera-systematic sigma (DetectionResult.camera_uncertainty)


class ApproachTracker:
    """Tracks one request at a time (a new request_id or carrier type starts a new track)."""

    def __init__(self, settings: TrackingSettings, catalogue: Catalogue, envelope, *,
                 motion: MotionNoise | None = None) -> None:
        self.settings = settings
        self.catalogue = catalogue
        self.envelope = envelope
        s = settings
        self.motion = motion or MotionNoise(s.accel_mm_s2, math.radians(s.yaw_accel_deg_s2),
                                            s.max_speed_mm_s / TOP_SPEED_SIGMAS,
                                            math.radians(s.max_yaw_rate_deg_s) / TOP_SPEED_SIGMAS)
        self.gate = {n: chi2_quantile(s.gate_probability, n) for n in (2, 3)}
        self._key: tuple[int, int] | None = None
        self._track: _Track | None = None
        self.resets = 0
        self._reset_logged: tuple[int, int] | None = None

    def end(self) -> None:
        """Forget the track (the request ended)."""
        self._key, self._track = None, None

    def update(self, request: DetectionRequest, t_s: float, result: DetectionResult,
               raw_pose: Pose | None, tails: Pose | None = None) -> Fused:
        """The result to answer for this frame of ``request`` (``t_s``: the frame's capture time).

        ``tails``: per element, how much wider than its one-sigma the frame's own validity check takes its
        random part (the Student-t widening of ``appliance.pose.checks``, >= 1): the frame is weighed with its
        random sigma widened so, and fused frames are judged as strictly as the frame alone."""
        key = (request.request_id, request.carrier_type)
        if key != self._key:
            self._key, self._track = key, None
        track = self._track
        if track is not None and (t_s - track.last_t_s) * 1000.0 > self.settings.max_gap_ms:
            track = self._track = None
        rows = evidence_rows(result, raw_pose)
        if rows is None or (track is None and rows != FULL):  # a track starts from a whole pose
            return Fused(result, result, frames=0 if track is None else track.filter.updates)
        assert raw_pose is not None and result.uncertainty is not None
        noise = random_part(result.uncertainty, result.camera_uncertainty)
        if tails is not None:
            noise = Pose(*(getattr(noise, e) * max(1.0, getattr(tails, e)) for e in ELEMENTS))
        if rows == NO_OFFSET:
            noise = Pose(noise.depth_mm * ONE_EDGE_DEPTH_FACTOR, noise.offset_mm, noise.yaw_deg * ONE_EDGE_YAW_FACTOR)
        z, R = measurement(raw_pose, noise, rows)
        if track is None:
            return self._answer(request, result, self._start(z, R, t_s, result, noise), "started")
        before = track.filter.copy()
        track.filter.predict(t_s)
        _, _, d2 = track.filter.innovation(z, R, rows)
        if d2 > self.gate[len(rows)]:
            # The vehicle may have braked or steered harder than the motion model expects: try that too.
            manoeuvre = before
            manoeuvre.predict(t_s, MANOEUVRE_NOISE_SCALE)
            _, _, d2m = manoeuvre.innovation(z, R, rows)
            if d2m <= self.gate[len(rows)]:
                track.filter, d2 = manoeuvre, d2m
        if d2 > self.gate[len(rows)]:
            track.rejected += 1
            # a refused frame says the frames disagree: it widens the track's uncertainty for a while
            track.nis.append((min(d2, REFUSED_NIS_CAP * self.gate[len(rows)]), len(rows)))
            if track.rejected < self.settings.reset_after_rejected or rows != FULL:
                return self._refuse(request, result, track, d2, len(rows))
            self._log_reset(request, d2, track.rejected)
            return self._answer(request, result, self._start(z, R, t_s, result, noise), "reset")
        track.filter.update(z, R, rows)
        track.rejected = 0
        track.last_t_s = t_s
        track.nis.append((d2, len(rows)))
        for i in rows:
            track.sigmas[ELEMENTS[i]].append(getattr(noise, ELEMENTS[i]))
        track.camera = result.camera_uncertainty
        return self._answer(request, result, track, "fused")

    # ------------------------------------------------------------------ parts
    def _start(self, z: np.ndarray, R: np.ndarray, t_s: float, result: DetectionResult, noise: Pose) -> _Track:
        n = self.settings.max_effective_frames
        self._track = _Track(CarrierFilter(z, R, t_s, self.motion), t_s,
                             {e: deque([getattr(noise, e)], maxlen=n) for e in ELEMENTS},
                             deque(maxlen=CONSISTENCY_WINDOW), camera=result.camera_uncertainty)
        return self._track

    def _log_reset(self, request: DetectionRequest, d2: float, rejected: int) -> None:
        self.resets += 1
        # Once per request at warning level: a scene that keeps resetting must not flood the log.
        level = logging.WARNING if self._reset_logged != self._key else logging.DEBUG
        self._reset_logged = self._key
        log.log(level, "request %d: track reset after %d frames in a row disagreed with it (Mahalanobis^2 %.1f "
                "> %.1f): carrier moved, another carrier, or a sharp turn", request.request_id, rejected, d2,
                self.gate[3])

    def _refuse(self, request: DetectionRequest, result: DetectionResult, track: _Track, d2: float,
                dof: int) -> Fused:
        detail = (f"frame disagrees with the track of the last {track.filter.updates} frames "
                  f"(Mahalanobis^2 {d2:.1f} > {self.gate[dof]:.1f})")
        refused = dataclasses.replace(result, code=ResultCode.LOW_CONFIDENCE, pose=None, detail=detail,
                                      failed_checks=(*result.failed_checks, TRACK_CHECK))
        pose, sigma = track.filter.pose()
        return Fused(refused, result, pose, sigma, track.filter.updates, "rejected")

    def tolerance(self, carrier_type: int, depth_mm: float) -> tuple[float, float, float]:
        """Tolerances (depth mm, offset mm, yaw deg) of the carrier type at this depth."""
        ct = self.catalogue.by_code(int(carrier_type))
        t = getattr(ct, "tolerance", None)
        dp, op, yd = DEFAULT_TOLERANCE if t is None else (t.depth_pct or 1.0, t.offset_pct or 1.0, t.yaw_deg or 1.0)
        return abs(depth_mm) * dp / 100.0, abs(depth_mm) * op / 100.0, yd

    def fused_sigma(self, track: _Track) -> tuple[Pose, Pose]:
        """The track's pose and its uncertainty as reported: scaled by the frames' consistency, floored
        for frame-to-frame correlated noise."""
        pose, sd = track.filter.pose()
        d2 = sum(d for d, _ in track.nis)
        dof = sum(n for _, n in track.nis)
        scale = math.sqrt(max(1.0, d2 / dof)) if dof else 1.0
        root_n = math.sqrt(self.settings.max_effective_frames)
        out = [max(scale * getattr(sd, e), min(track.sigmas[e]) / root_n) for e in ELEMENTS]
        if track.camera is not None:  # the camera's systematic error is the same in every frame: not averaged
            out = [math.hypot(v, getattr(track.camera, e)) for v, e in zip(out, ELEMENTS)]
        return pose, Pose(*out)

    def _answer(self, request: DetectionRequest, result: DetectionResult, track: _Track, event: str) -> Fused:
        pose, sigma = self.fused_sigma(track)
        n = track.filter.updates
        tol = self.tolerance(request.carrier_type, pose.depth_mm)
        k = self.settings.uncertainty_sigmas
        sds = (sigma.depth_mm, sigma.offset_mm, sigma.yaw_deg)
        fits = all(k * sd <= t for sd, t in zip(sds, tol))
        d = pose.minus(request.expected)
        inside = abs(d.depth_mm) <= self.envelope.depth_mm and abs(d.offset_mm) <= self.envelope.offset_mm \
            and abs(d.yaw_deg) <= self.envelope.yaw_deg
        if n >= self.settings.min_frames and fits and inside:
            confidence = math.prod(math.erf(t / (sd * math.sqrt(2.0))) for sd, t in zip(sds, tol))
            if result.landmarks is not None:
                confidence *= float(np.clip(np.mean(result.landmarks.confidence), 0.0, 1.0))
            fused = dataclasses.replace(result, code=ResultCode.OK, pose=pose, uncertainty=sigma, detail="",
                                        failed_checks=(), confidence=confidence)
            return Fused(fused, result, pose, sigma, n, event, True)
        return Fused(result, result, pose, sigma, n, event)
