"""Public API of the synthetic generator (implementation follows in this module).

``render_sample`` turns one scene description into an RGB-D frame with ground truth;
``approach_sequence`` yields the frames of a vehicle driving straight towards a carrier
(used by the RealSense recording writer and the ``synthetic`` camera plugin);
``generate`` writes a dataset in the layout of shared/spec/dataset-format.md.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from appliance.catalogue import CarrierType, Catalogue
from appliance.dataset import FrameRequest
from appliance.domain import RGBDFrame
from appliance.geometry import RigidTransform

if TYPE_CHECKING:  # pragma: no cover
    from appliance.synth.scene import SceneOptions, SceneSpec


class CarrierTruth(NamedTuple):
    """One carrier in view; a tuple so it can go straight into ``DatasetWriter.add``."""

    carrier_type: CarrierType
    model_to_camera: RigidTransform  # BOP cam_R_m2c / cam_t_m2c, mm
    visible_fraction: float          # visible pixels / pixels it would cover alone, 0..1


@dataclass(slots=True)
class RenderedSample:
    """One rendered frame and its ground truth.

    ``carriers[request.target]`` is the carrier that answers the request (``target`` None:
    the requested type is not in view). ``landmarks_px`` are the target's face corners
    (4, 2) in pixels, order TL, TR, BR, BL, or None without a target. ``true_depth_mm`` is
    the noise-free depth (float32 mm, 0 where nothing is hit) before the sensor model.
    """

    frame: RGBDFrame
    vehicle_from_camera: RigidTransform
    carriers: list[CarrierTruth]
    request: FrameRequest
    landmarks_px: np.ndarray | None
    true_depth_mm: np.ndarray
    spec: SceneSpec


def render_sample(spec: SceneSpec, catalogue: Catalogue | None = None) -> RenderedSample:
    """Render one scene: colour, D455-like aligned depth, ground truth and the PLC request.

    Deterministic: the same ``spec`` gives bit-identical images. ``catalogue`` defaults
    to ``load_catalogue()``; it must contain every carrier type named in ``spec``.
    """
    raise NotImplementedError("render_sample: implementation in progress")


def approach_sequence(
    rng: np.random.Generator,
    carrier_type: CarrierType | str,
    frames: int,
    fps: float = 15.0,
    *,
    resolution: tuple[int, int] = (640, 480),
    start_depth_mm: float = 3500.0,
    end_depth_mm: float = 800.0,
    catalogue: Catalogue | None = None,
    options: SceneOptions | None = None,
) -> Iterator[RenderedSample]:
    """Yield ``frames`` samples of a vehicle driving towards one carrier of ``carrier_type``.

    The scene (carrier, background, lighting) is fixed; the vehicle moves from about
    ``start_depth_mm`` to ``end_depth_mm`` (carrier depth in the vehicle frame) with a small
    lateral offset and slow steering, at ``fps`` frames per second. Each sample's
    ``frame.timestamp_s`` is ``k / fps`` and ``frame.frame_number`` is ``k``; the request
    asks for ``carrier_type`` with one perturbation held fixed in the world.
    """
    raise NotImplementedError("approach_sequence: implementation in progress")


def generate(
    out_dir: Path | str,
    frames: int,
    seed: int,
    split: str = "train",
    types: list[str] | None = None,
    *,
    resolution: tuple[int, int] | None = None,
    options: SceneOptions | None = None,
    scene_size: int = 100,
    catalogue: Catalogue | None = None,
) -> int:
    """Write ``frames`` samples into ``out_dir`` (BOP layout, ``split``); returns frames written.

    Frame ``i`` depends only on (``seed``, ``split``, ``i``). ``types`` limits the target
    carrier types (names; default all). ``resolution`` (w, h) fixes the image size; None
    mixes 640x480, 848x480 and 1280x720.
    """
    raise NotImplementedError("generate: implementation in progress")
