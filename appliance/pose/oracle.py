"""ORACLE landmark detector: ground-truth corners plus pixel noise. For testing, NOT the product.

It exists to evaluate pose estimation and validity in isolation from the CNN: eval's
``--detector oracle[:sigma_px]`` marks every figure it produces "ORACLE LANDMARKS".
Whoever runs it sets the truth of the next frame with ``set_truth``; with no target in
view it returns the corners of a carrier at the *expected* pose with full confidence,
the worst a detector could do, so that validity has to refuse from the depth alone.
"""

from __future__ import annotations

import zlib
from typing import Any, ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from appliance.catalogue import CarrierType
from appliance.detector import LandmarkDetector
from appliance.domain import Landmarks, Pose, RGBDFrame
from appliance.geometry import RigidTransform, project_landmarks

ORACLE_LABEL = "ORACLE LANDMARKS, not the product"


class OracleOptions(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    sigma_px: float = Field(0.0, ge=0, le=100, description="Gaussian noise added to each landmark coordinate, pixels.")
    seed: int = Field(0, ge=0, description="Noise seed; the noise of a frame depends on (seed, frame key).")
    no_target: str = Field("hallucinate", pattern="^(hallucinate|none)$",
                           description="Without a target: 'hallucinate' corners at the expected pose with full "
                                       "confidence, or 'none' (zero confidence).")


def parse_oracle_spec(spec: str) -> OracleOptions:
    """``oracle``, ``oracle:1.5`` or ``oracle:1.5:none``."""
    parts = spec.split(":")
    if parts[0] != "oracle" or len(parts) > 3:
        raise ValueError(f"{spec!r}: expected oracle[:sigma_px[:hallucinate|none]]")
    kw: dict[str, Any] = {}
    if len(parts) > 1 and parts[1]:
        try:
            kw["sigma_px"] = float(parts[1])
        except ValueError as exc:
            raise ValueError(f"{spec!r}: sigma_px {parts[1]!r} is not a number") from exc
    if len(parts) > 2:
        kw["no_target"] = parts[2]
    return OracleOptions(**kw)


def true_landmarks(carrier: CarrierType, model_to_camera: RigidTransform, frame: RGBDFrame) -> np.ndarray:
    """Ground-truth corner pixels (4, 2) of a carrier from its BOP model-to-camera transform."""
    return frame.intrinsics.project(model_to_camera.apply(carrier.landmarks_model()))


class OracleLandmarkDetector(LandmarkDetector):
    key: ClassVar[str] = "oracle"

    def __init__(self, options: OracleOptions | dict | None = None) -> None:
        if not isinstance(options, OracleOptions):
            options = OracleOptions(**(options or {}))
        super().__init__(options)
        self._truth: np.ndarray | None = None
        self._key = 0

    def set_truth(self, points: np.ndarray | None, key: int | str = 0) -> None:
        """Corners (4, 2) of the next frame's target, or None when it has none; ``key`` seeds its noise."""
        self._truth = None if points is None else np.asarray(points, dtype=float).reshape(4, 2)
        self._key = zlib.crc32(str(key).encode()) if isinstance(key, str) else int(key)

    def detect(self, frame: RGBDFrame, carrier: CarrierType, expected: Pose,
               vehicle_from_camera: RigidTransform) -> Landmarks:
        o: OracleOptions = self.options
        conf = np.ones(4)
        if self._truth is not None:
            pts = self._truth.copy()
        else:
            pts = project_landmarks(expected, carrier.face.width_mm, carrier.face.height_mm,
                                    vehicle_from_camera.inverse(), frame.intrinsics)
            if o.no_target == "none":
                conf = np.zeros(4)
        if o.sigma_px > 0:
            rng = np.random.default_rng([o.seed, self._key & 0xFFFFFFFF])
            pts = pts + rng.normal(0.0, o.sigma_px, size=pts.shape)
        return Landmarks(pts, conf)
