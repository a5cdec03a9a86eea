"""The contract every landmark detector plugin fills in.

A detector finds the four front-face corners (TL, TR, BR, BL) of one carrier
in a frame, given the request: the carrier type and the expected pose, from
which it derives its own region of interest. It returns full-image pixel
coordinates with a confidence per landmark; pose estimation and validity come
after it and do not care how the landmarks were found.
"""

from __future__ import annotations

import abc
import asyncio
from typing import Any, ClassVar

import numpy as np

from appliance.catalogue import CarrierType
from appliance.domain import Landmarks, Pose, RGBDFrame
from appliance.geometry import RigidTransform


class LandmarkDetector(abc.ABC):
    key: ClassVar[str]
    #: True when ``detect`` takes ``hint=``: where the corners were in a frame moments ago
    #: (same request), so that it can look there first instead of searching the whole envelope.
    #: A class or instance attribute (a detector may make it an option).
    uses_hint: bool = False

    def __init__(self, options: Any) -> None:
        self.options = options

    @classmethod
    def check_model_files(cls, options: Any) -> None:
        """Check the model files ``options`` name without loading them (``validate-config``); raises
        ModelError naming the file and what is wrong. A detector without model files has nothing to check."""

    def load(self) -> None:
        """Load and warm up the model (blocking). Raises ModelError with a clear message."""

    async def open(self) -> None:
        await asyncio.to_thread(self.load)

    async def close(self) -> None:
        """Release the model; safe to call twice."""

    def model_sha256(self) -> str | None:
        """The sha256 of the model file loaded now (the web page shows it); None for a detector without a
        model file, or before ``load``."""
        return None

    @abc.abstractmethod
    def detect(self, frame: RGBDFrame, carrier: CarrierType, expected: Pose,
               vehicle_from_camera: RigidTransform) -> Landmarks:
        """Blocking; landmarks in full-image pixels (u, v), order TL, TR, BR, BL.

        A detector with ``uses_hint`` also takes ``hint``: (4, 2) pixels of the same corners
        in a recent frame. It is a starting point only; when the corners are not confidently
        found there, the detector searches as without it."""

    def locate(self, frame: RGBDFrame, carrier: CarrierType, expected: Pose,
               vehicle_from_camera: RigidTransform) -> np.ndarray | None:
        """Blocking; roughly where the corners are, (4, 2) pixels, as a ``hint`` for ``detect`` on a
        later frame, or None when not confidently found. A detector may skip refinement here."""
        lm = self.detect(frame, carrier, expected, vehicle_from_camera)
        return lm.points if np.all(np.asarray(lm.confidence) >= 0.5) else None
