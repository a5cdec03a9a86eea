"""Region of interest, crop, resize, normalisation and depth masking of the landmark network.

numpy/OpenCV only: training (appliance.training) and inference (plugins/detectors/onnx_landmarks.py)
both call these functions with the ``InputSpec`` stored next to the model, so what the network
saw in training is what it sees on the vehicle.

Pixel convention: integer coordinates are pixel centres (OpenCV). A crop is a uniform scale
``s`` and an origin ``(x0, y0)`` in image coordinates of the crop's top-left *edge*:
crop ``j = s * (u - x0) - 0.5``, image ``u = x0 + (j + 0.5) / s``; ``cv2.warpAffine`` with this
matrix samples exactly there, so landmarks found in the crop map back to the image exactly.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import cv2
import numpy as np

from appliance.catalogue import CarrierType
from appliance.domain import Pose, RGBDFrame
from appliance.geometry import CameraIntrinsics, RigidTransform, model_to_camera

# Depth states in channel 1 of the depth input.
DEPTH_VALID, DEPTH_MISSING, DEPTH_BACKGROUND = 1.0, 0.0, -1.0
COLOUR_MEAN, COLOUR_STD = 0.5, 0.25
MIN_Z_MM = 100.0  # points nearer than this (or behind the camera) are clamped before projecting


@dataclass(frozen=True, slots=True)
class InputSpec:
    """Everything that defines the network input; stored in the model's json sidecar."""

    width: int = 128
    height: int = 128
    envelope_depth_mm: float = 200.0
    envelope_offset_mm: float = 200.0
    envelope_yaw_deg: float = 10.0
    roi_margin_mm: float = 100.0
    refine_margin: float = 0.15         # tight crop: landmark box grown by this fraction of its size per side
    depth_range_mm: float = 500.0       # (depth - reference) / this
    background_margin_mm: float = 300.0  # depth beyond face + envelope + this is background

    def to_dict(self) -> dict[str, float | int]:
        return asdict(self)

    @staticmethod
    def from_dict(d: dict) -> InputSpec:
        known = {f.name for f in fields(InputSpec)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"input spec has unknown keys {unknown}")
        return InputSpec(**d)


@dataclass(frozen=True, slots=True)
class Crop:
    """A uniform-scale window of the image: crop = s * (image - origin) - 0.5."""

    x0: float
    y0: float
    scale: float
    width: int
    height: int

    def matrix(self) -> np.ndarray:
        s = self.scale
        return np.array([[s, 0.0, -s * self.x0 - 0.5], [0.0, s, -s * self.y0 - 0.5]], dtype=np.float64)

    def to_crop(self, uv: np.ndarray) -> np.ndarray:
        uv = np.asarray(uv, dtype=np.float64)
        return (uv - np.array([self.x0, self.y0])) * self.scale - 0.5

    def to_image(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=np.float64)
        return (xy + 0.5) / self.scale + np.array([self.x0, self.y0])

    @staticmethod
    def around(box: tuple[float, float, float, float], width: int, height: int) -> Crop:
        """The smallest crop of the input's aspect that holds ``box`` (x0, y0, x1, y1, edge coords), centred."""
        x0, y0, x1, y1 = box
        bw, bh = max(x1 - x0, 1e-3), max(y1 - y0, 1e-3)
        scale = min(width / bw, height / bh)
        cx, cy = (x0 + x1) / 2.0, (y0 + y1) / 2.0
        return Crop(cx - width / (2.0 * scale), cy - height / (2.0 * scale), scale, width, height)


@dataclass(slots=True)
class NetInput:
    """One preprocessed crop: network tensors plus what is needed to map results back."""

    colour: np.ndarray    # (3, H, W) float32
    depth: np.ndarray     # (2, H, W) float32: normalised depth, state (valid / missing / background)
    geometry: np.ndarray  # (2,) float32: hypothesised face width / W and height / H in the crop
    crop: Crop
    reference_mm: float


def project_clamped(intr: CameraIntrinsics, pts_cam: np.ndarray) -> np.ndarray:
    p = np.array(pts_cam, dtype=np.float64)
    p[..., 2] = np.maximum(p[..., 2], MIN_Z_MM)
    return intr.project(p)


def face_corners_camera(carrier: CarrierType, pose: Pose, camera_from_vehicle: RigidTransform,
                        grow_mm: float = 0.0) -> np.ndarray:
    """Face corners (4, 3) TL, TR, BR, BL in the camera frame, the face grown by ``grow_mm`` per side."""
    hw, h = carrier.face.width_mm / 2.0 + grow_mm, carrier.face.height_mm
    model = np.array([[0.0, hw, h + grow_mm], [0.0, -hw, h + grow_mm], [0.0, -hw, -grow_mm], [0.0, hw, -grow_mm]])
    return model_to_camera(pose, camera_from_vehicle).apply(model)


def reference_depth_mm(carrier: CarrierType, expected: Pose, camera_from_vehicle: RigidTransform) -> float:
    """Camera z of the face centre at the expected pose: the zero of the normalised depth."""
    centre = np.array([[0.0, 0.0, carrier.face.height_mm / 2.0]])
    return float(max(model_to_camera(expected, camera_from_vehicle).apply(centre)[0, 2], MIN_Z_MM))


def envelope_box(carrier: CarrierType, expected: Pose, camera_from_vehicle: RigidTransform,
                 intr: CameraIntrinsics, spec: InputSpec) -> tuple[float, float, float, float]:
    """Image box (edge coordinates) holding the face, grown by the margin, at every envelope extreme."""
    hw, h, m = carrier.face.width_mm / 2.0 + spec.roi_margin_mm, carrier.face.height_mm, spec.roi_margin_mm
    model = np.array([[hw, h + m], [-hw, h + m], [-hw, -m], [hw, -m]])          # (y, z) of the grown face
    yaw = np.radians(expected.yaw_deg + _STEPS * spec.envelope_yaw_deg)           # (3,)
    c, s = np.cos(yaw), np.sin(yaw)
    # vehicle-frame corners for every (depth, offset, yaw) step: x = d - s*y, y = o + c*y, z
    d = expected.depth_mm + _STEPS * spec.envelope_depth_mm
    o = expected.offset_mm + _STEPS * spec.envelope_offset_mm
    x = d[:, None, None, None] - s[None, None, :, None] * model[None, None, None, :, 0]
    y = o[None, :, None, None] + c[None, None, :, None] * model[None, None, None, :, 0]
    z = np.broadcast_to(model[:, 1], x.shape)
    pts = np.stack(np.broadcast_arrays(x, y, z), axis=-1).reshape(-1, 3)
    uv = project_clamped(intr, camera_from_vehicle.apply(pts))
    return (float(uv[:, 0].min()) - 0.5, float(uv[:, 1].min()) - 0.5,
            float(uv[:, 0].max()) + 0.5, float(uv[:, 1].max()) + 0.5)


_STEPS = np.array([-1.0, 0.0, 1.0])


def quad_box(quad_uv: np.ndarray, margin: float) -> tuple[float, float, float, float]:
    """Box around four image points, grown by ``margin`` times its size on every side."""
    q = np.asarray(quad_uv, dtype=np.float64)
    x0, y0 = q.min(axis=0)
    x1, y1 = q.max(axis=0)
    gx, gy = (x1 - x0) * margin, (y1 - y0) * margin
    g = max(gx, gy, 4.0)  # one grow for both axes keeps a flat face's box from collapsing vertically
    return float(x0 - g), float(y0 - g), float(x1 + g), float(y1 + g)


def quad_geometry(quad_crop: np.ndarray, spec: InputSpec) -> np.ndarray:
    """Face size (mean edge lengths) of a quad in crop pixels, as fractions of the input size."""
    q = np.asarray(quad_crop, dtype=np.float64)
    w = (np.linalg.norm(q[1] - q[0]) + np.linalg.norm(q[2] - q[3])) / 2.0
    h = (np.linalg.norm(q[3] - q[0]) + np.linalg.norm(q[2] - q[1])) / 2.0
    return np.array([w / spec.width, h / spec.height], dtype=np.float32)


def background_limit_mm(carrier: CarrierType, reference_mm: float, spec: InputSpec) -> float:
    """Depth beyond which a pixel cannot be on the face anywhere in the envelope."""
    yaw_reach = carrier.face.width_mm / 2.0 * math.sin(math.radians(spec.envelope_yaw_deg))
    return reference_mm + spec.envelope_depth_mm + yaw_reach + spec.background_margin_mm


def crop_images(color: np.ndarray, depth: np.ndarray, crop: Crop, depth_scale_mm: float = 1.0
                ) -> tuple[np.ndarray, np.ndarray]:
    """Colour (bilinear) and depth (nearest: no blending across edges or with missing depth) crops.

    ``depth`` is raw sensor units (uint16) or mm (float) times ``depth_scale_mm``; cropping the raw
    image first spares converting the whole frame. Outside the image: black colour, depth 0 (missing).
    Returns the colour crop and the depth crop in float32 mm."""
    M = crop.matrix()
    size = (crop.width, crop.height)
    c = cv2.warpAffine(color, M, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    d = cv2.warpAffine(depth, M, size, flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    d = d.astype(np.float32, copy=False)
    if depth_scale_mm != 1.0:
        d = d * np.float32(depth_scale_mm)
    return c, d


def normalise(color_crop: np.ndarray, depth_crop_mm: np.ndarray, reference_mm: float, background_mm: float,
              spec: InputSpec) -> tuple[np.ndarray, np.ndarray]:
    """uint8 RGB crop and float mm depth crop to the network's (3, H, W) and (2, H, W) float32 tensors.

    Missing depth (0) gets value 0 and state 0; depth beyond ``background_mm`` is background:
    state -1, value 0 and its colour blanked to the mean, as in the study."""
    d = depth_crop_mm.astype(np.float32, copy=False)
    valid = (d > 0).astype(np.float32)
    background = (d > np.float32(background_mm)).astype(np.float32)   # implies valid
    keep = valid - background
    depth = np.empty((2,) + d.shape, np.float32)
    np.subtract(d, np.float32(reference_mm), out=depth[0])
    depth[0] *= np.float32(1.0 / spec.depth_range_mm)
    np.clip(depth[0], -2.0, 2.0, out=depth[0])
    depth[0] *= keep
    np.subtract(keep, background, out=depth[1])   # DEPTH_VALID 1, DEPTH_MISSING 0, DEPTH_BACKGROUND -1
    colour = np.empty((3,) + d.shape, np.float32)
    np.copyto(colour, color_crop.transpose(2, 0, 1), casting="unsafe")
    colour *= np.float32(1.0 / (255.0 * COLOUR_STD))
    colour -= np.float32(COLOUR_MEAN / COLOUR_STD)
    colour *= (1.0 - background)[None]
    return colour, depth


def prepare(frame: RGBDFrame, carrier: CarrierType, expected: Pose, camera_from_vehicle: RigidTransform,
            spec: InputSpec, crop: Crop | None = None, quad_uv: np.ndarray | None = None) -> NetInput:
    """Network input for one pass.

    First pass: ``crop`` and ``quad_uv`` None: the envelope crop of the expected pose, with the
    expected face as the size hypothesis. Later passes: ``quad_uv`` is the previous prediction
    (image pixels) and ``crop`` the window to look in (default: tight around ``quad_uv``)."""
    intr = frame.intrinsics
    if quad_uv is None:
        quad_uv = project_clamped(intr, face_corners_camera(carrier, expected, camera_from_vehicle))
    if crop is None:
        crop = Crop.around(envelope_box(carrier, expected, camera_from_vehicle, intr, spec), spec.width, spec.height)
    ref = reference_depth_mm(carrier, expected, camera_from_vehicle)
    return prepare_arrays(frame.color, frame.depth, carrier, ref, crop, quad_uv, spec, frame.depth_scale_mm)


def prepare_arrays(color: np.ndarray, depth: np.ndarray, carrier: CarrierType, reference_mm: float,
                   crop: Crop, quad_uv: np.ndarray, spec: InputSpec, depth_scale_mm: float = 1.0) -> NetInput:
    """``depth``: raw units times ``depth_scale_mm`` (a frame's uint16 depth), or mm with scale 1."""
    c, d = crop_images(color, depth, crop, depth_scale_mm)
    colour, depth = normalise(c, d, reference_mm, background_limit_mm(carrier, reference_mm, spec), spec)
    return NetInput(colour, depth, quad_geometry(crop.to_crop(quad_uv), spec), crop, reference_mm)


def refine_crop(quad_uv: np.ndarray, spec: InputSpec) -> Crop:
    """The tight crop of a refinement pass around predicted landmarks."""
    return Crop.around(quad_box(quad_uv, spec.refine_margin), spec.width, spec.height)


def recentred_crop(previous: Crop, quad_uv: np.ndarray) -> Crop:
    """The previous crop's window moved to centre on a prediction (misplacement beyond the envelope)."""
    cx, cy = np.asarray(quad_uv, dtype=np.float64).mean(axis=0)
    half_w, half_h = previous.width / (2.0 * previous.scale), previous.height / (2.0 * previous.scale)
    return Crop(float(cx) - half_w, float(cy) - half_h, previous.scale, previous.width, previous.height)


def near_border(points_crop: np.ndarray, crop: Crop, fraction: float) -> bool:
    """True when any point lies within ``fraction`` of the crop size of its border."""
    p = np.asarray(points_crop, dtype=np.float64)
    mx, my = fraction * crop.width, fraction * crop.height
    return bool(np.any(p[:, 0] < mx - 0.5) or np.any(p[:, 0] > crop.width - 0.5 - mx)
                or np.any(p[:, 1] < my - 0.5) or np.any(p[:, 1] > crop.height - 0.5 - my))
