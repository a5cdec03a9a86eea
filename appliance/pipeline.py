"""The perception path as one pure function: frame + request -> result.

``Pipeline.process`` is what the service, ``eval``, ``bench`` and the demo all call, so
what is measured is what runs on the vehicle:

    landmarks (detector plugin; it derives its own region of interest from the request)
    -> pose (plane, edges, regions, PnP, neighbours; appliance.pose.estimator)
    -> validity (result code, VALID; appliance.pose.validity)

It never raises for a bad frame or request: an unknown carrier type is
UNKNOWN_CARRIER_TYPE, an expected pose that is not finite BAD_REQUEST, a detector or
estimator failure INTERNAL_ERROR with the reason in ``detail``. Per-stage wall times
(ms) are in ``stage_ms``. ``method="paper"`` runs the study's positioning instead
(appliance.pose.paper), which has no validity checks.
"""

from __future__ import annotations

import abc
import logging
import math
import time
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from appliance.catalogue import Catalogue
from appliance.detector import LandmarkDetector
from appliance.domain import DetectionRequest, DetectionResult, Landmarks, Pose, ResultCode, RGBDFrame
from appliance.geometry import RigidTransform
from appliance.pose.completion import place_unsure_corners
from appliance.pose.estimator import PoseEstimator
from appliance.pose.evidence import Evidence
from appliance.pose.paper import PaperPositioner
from appliance.pose.settings import PoseSettings, ValiditySettings
from appliance.pose.validity import Envelope, EnvelopeLike, judge

log = logging.getLogger(__name__)

METHODS = ("ours", "paper")


@dataclass(slots=True)
class Trace:
    """What ``process_traced`` saw on the way: the estimate even when the result is not valid."""

    result: DetectionResult
    estimate: Evidence | None = None
    raw_pose: Pose | None = None   # the pose computed, valid or not
    detected: Landmarks | None = None  # the detector's landmarks, as validity judged them


class PerceptionPipeline(abc.ABC):
    """What the service serves requests with: ``Pipeline`` below, or a test's stand-in.

    ``process_traced`` is the one method to fill in; the others are optional capabilities with
    defaults that say "not there" (no model to load, no hints, no model hash)."""

    #: True when ``process_traced`` gives, in ``Trace.raw_pose``, the pose computed for every result,
    #: valid or not: the tracker of continuous requests and the standing fusion weigh those poses,
    #: and stay off for a pipeline without them.
    traces_raw_pose: ClassVar[bool] = False

    async def open(self) -> None:
        """Load the model (``timeouts.model_load_timeout_ms`` bounds it). Default: nothing to load."""

    async def close(self) -> None:
        """Release the model; safe to call twice. Default: nothing to release."""

    @property
    def uses_hint(self) -> bool:
        """True when ``process`` looks first where ``locate`` (or the last valid result) put the corners."""
        return False

    def model_sha256(self) -> str | None:
        """The sha256 of the landmark model serving now (a reload changes it); None when there is none."""
        return None

    def locate(self, frame: RGBDFrame, request: DetectionRequest,
               vehicle_from_camera: RigidTransform | None = None) -> np.ndarray | None:
        """Where the corners are in ``frame``, (4, 2) pixels, as a hint for ``process``; None when not sure.
        Default: never sure (a pipeline without ``uses_hint``)."""
        return None

    @abc.abstractmethod
    def process_traced(self, frame: RGBDFrame, request: DetectionRequest,
                       vehicle_from_camera: RigidTransform | None = None, hint: np.ndarray | None = None) -> Trace:
        """The result for one request on one frame, with what was seen on the way (blocking; never raises
        for bad input)."""

    def process(self, frame: RGBDFrame, request: DetectionRequest,
                vehicle_from_camera: RigidTransform | None = None, hint: np.ndarray | None = None) -> DetectionResult:
        """The result for one request on one frame (blocking; never raises for bad input).

        ``hint``: (4, 2) pixels of the corners in a recent frame for the same request (see
        ``locate``); a pipeline with ``uses_hint`` looks there first. The result still comes
        from this frame alone."""
        return self.process_traced(frame, request, vehicle_from_camera, hint).result


class Pipeline(PerceptionPipeline):
    """The product's perception path: the detector plugin, then pose, then validity."""

    traces_raw_pose: ClassVar[bool] = True

    def __init__(self, catalogue: Catalogue, detector: LandmarkDetector, pose: PoseSettings | None = None,
                 validity: ValiditySettings | None = None, envelope: EnvelopeLike | None = None,
                 method: str = "ours") -> None:
        if method not in METHODS:
            raise ValueError(f"method {method!r}: expected one of {', '.join(METHODS)}")
        self.catalogue = catalogue
        self.detector = detector
        self.pose_settings = pose or PoseSettings()
        self.validity = validity or ValiditySettings()
        self.envelope = envelope or Envelope()
        self.method = method
        self.estimator = PoseEstimator(self.pose_settings)
        self.estimator.prepare(catalogue)
        self.paper = PaperPositioner(self.pose_settings)

    async def open(self) -> None:
        await self.detector.open()  # the detector holds the model

    async def close(self) -> None:
        await self.detector.close()

    @property
    def uses_hint(self) -> bool:
        return bool(self.detector.uses_hint)

    def model_sha256(self) -> str | None:
        return self.detector.model_sha256()

    def locate(self, frame: RGBDFrame, request: DetectionRequest,
               vehicle_from_camera: RigidTransform | None = None) -> np.ndarray | None:
        """Where the corners are in ``frame`` (a frame from before the request, while the one to
        answer from is awaited): a hint for ``process``, or None when the detector is not sure."""
        carrier = self.catalogue.by_code(int(request.carrier_type))
        T = vehicle_from_camera or frame.vehicle_from_camera
        if carrier is None or T is None or not request.expected.is_finite():
            return None
        try:
            points = self.detector.locate(frame, carrier, request.expected, T)
        except Exception:  # only a hint: the request itself will report a detector failure
            log.debug("locate: detector failed", exc_info=True)
            return None
        return None if points is None else np.asarray(points, dtype=np.float64)

    def process_traced(self, frame: RGBDFrame, request: DetectionRequest,
                       vehicle_from_camera: RigidTransform | None = None, hint: np.ndarray | None = None) -> Trace:
        t0 = time.perf_counter()
        stage: dict[str, float] = {}

        def done(code: ResultCode, detail: str = "", **kw: object) -> DetectionResult:
            stage["total"] = (time.perf_counter() - t0) * 1000.0
            return DetectionResult(code, detail=detail, stage_ms=dict(stage), **kw)  # type: ignore[arg-type]

        carrier = self.catalogue.by_code(int(request.carrier_type))
        if carrier is None:
            return Trace(done(ResultCode.UNKNOWN_CARRIER_TYPE,
                              f"carrier type {request.carrier_type} is not in the catalogue "
                              f"(known: {', '.join(f'{t.code} {t.name}' for t in self.catalogue)})"))
        if not request.expected.is_finite():
            return Trace(done(ResultCode.BAD_REQUEST, "expected pose is not a finite number"))
        T = vehicle_from_camera or frame.vehicle_from_camera
        if T is None:
            return Trace(done(ResultCode.INTERNAL_ERROR, "no camera mounting (vehicle_from_camera) for this frame"))

        t = time.perf_counter()
        try:
            if hint is not None and self.detector.uses_hint:
                landmarks = self.detector.detect(frame, carrier, request.expected, T, hint=hint)
            else:
                landmarks = self.detector.detect(frame, carrier, request.expected, T)
        except Exception as exc:  # any detector failure is this request's INTERNAL_ERROR, not the service's
            log.debug("detector failed", exc_info=True)
            return Trace(done(ResultCode.INTERNAL_ERROR, f"landmark detector failed: {type(exc).__name__}: {exc}"))
        stage["landmarks"] = (time.perf_counter() - t) * 1000.0
        if not isinstance(landmarks, Landmarks):
            return Trace(done(ResultCode.INTERNAL_ERROR, f"landmark detector returned {type(landmarks).__name__}"))

        try:
            if self.method == "paper":
                return self._paper(frame, carrier, landmarks, T, stage, done)
            t = time.perf_counter()
            est = self.estimator.estimate(frame, landmarks, carrier, T,
                                          window=self.estimator.search_window(request.expected, self.envelope))
            stage["pose"] = (time.perf_counter() - t) * 1000.0
            t = time.perf_counter()
            verdict = judge(est, landmarks, request.expected, self.validity, self.envelope)
            stage["validity"] = (time.perf_counter() - t) * 1000.0
            t = time.perf_counter()
            reported = self._place_unsure(landmarks, est, carrier, frame, T, request.expected)
            stage["placement"] = (time.perf_counter() - t) * 1000.0
        except Exception as exc:  # a bug or a frame we did not foresee: answer, log, keep serving
            log.warning("pose estimation failed on frame %s: %s", frame.frame_number, exc, exc_info=True)
            return Trace(done(ResultCode.INTERNAL_ERROR, f"pose estimation failed: {type(exc).__name__}: {exc}",
                              landmarks=landmarks))
        valid = verdict.code is ResultCode.OK
        result = done(verdict.code, verdict.detail, pose=est.pose if valid else None,
                      confidence=verdict.confidence, landmarks=reported,
                      uncertainty=est.sigma, camera_uncertainty=est.camera_sigma, failed_checks=verdict.failed)
        return Trace(result, est, est.pose, landmarks)

    def _place_unsure(self, landmarks: Landmarks, est: Evidence, carrier, frame: RGBDFrame,
                      T: RigidTransform, expected: Pose) -> Landmarks:
        """The landmarks to report: hidden corners where the pose and the known rectangle put them
        (reported only: the pose and its validity were judged on the detector's corners)."""
        ps = self.pose_settings
        if ps.place_unsure_below <= 0:
            return landmarks
        placed = place_unsure_corners(self.estimator, est, frame, landmarks, carrier, T, expected, self.envelope,
                                      ps.place_unsure_below, ps.place_max_residual_px, ps.place_envelope_factor)
        return landmarks if placed is None else placed.landmarks

    def _paper(self, frame: RGBDFrame, carrier, landmarks: Landmarks, T: RigidTransform,
               stage: dict[str, float], done) -> Trace:
        t = time.perf_counter()
        res = self.paper.estimate(frame, landmarks, carrier, T)
        stage["pose"] = (time.perf_counter() - t) * 1000.0
        stage["validity"] = 0.0
        if res.pose is None or not res.pose.is_finite():
            return Trace(done(ResultCode.NO_CARRIER, res.detail or "no pose", landmarks=landmarks))
        conf = float(np.clip(np.mean(landmarks.confidence), 0.0, 1.0)) if math.isfinite(
            float(np.mean(landmarks.confidence))) else 0.0
        return Trace(done(ResultCode.OK, "", pose=res.pose, confidence=conf, landmarks=landmarks), None, res.pose)
