"""Tiny hand-built RGB-D frames: a flat coloured face on a far background, exact ground truth.

Independent of the synthetic generator so preprocessing, training and the detector can be
tested on frames whose every pixel is known.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from appliance.catalogue import Catalogue, CarrierType
from appliance.dataset import DatasetWriter, FrameRequest
from appliance.domain import Pose, RGBDFrame
from appliance.geometry import CameraIntrinsics, CameraMounting, RigidTransform, model_to_camera

MOUNTING = CameraMounting(x_mm=0.0, y_mm=0.0, z_mm=600.0, pitch_deg=12.0)


def intrinsics(width: int = 320, height: int = 240) -> CameraIntrinsics:
    return CameraIntrinsics(width, height, 0.62 * width, 0.62 * width, width / 2 - 0.5, height / 2 - 0.5)


def render(carrier: CarrierType, pose: Pose, intr: CameraIntrinsics, rng: np.random.Generator,
           mounting: CameraMounting = MOUNTING) -> tuple[RGBDFrame, RigidTransform, RigidTransform]:
    """Frame, vehicle_from_camera and model_to_camera of one face at ``pose``."""
    v2c = mounting.camera_from_vehicle()
    m2c = model_to_camera(pose, v2c)
    hw, h = carrier.face.width_mm / 2, carrier.face.height_mm
    corners = m2c.apply(np.array([[0, hw, h], [0, -hw, h], [0, -hw, 0], [0, hw, 0]], dtype=float))
    uv = intr.project(corners)
    colour = np.empty((intr.height, intr.width, 3), np.uint8)
    colour[:] = rng.integers(30, 90, 3)
    colour = np.clip(colour.astype(int) + rng.integers(-12, 12, colour.shape), 0, 255).astype(np.uint8)
    depth = np.full((intr.height, intr.width), 6000, np.uint16)
    mask = np.zeros((intr.height, intr.width), np.uint8)
    cv2.fillConvexPoly(mask, np.round(uv * 16).astype(np.int32), 1, cv2.LINE_8, shift=4)
    # depth of the face plane along each pixel's ray
    n, p0 = m2c.R[:, 0], m2c.t
    u, v = np.meshgrid(np.arange(intr.width), np.arange(intr.height))
    rays = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u, dtype=float)], -1)
    z = (n @ p0) / (rays @ n)
    on = mask.astype(bool)
    depth[on] = np.clip(np.rint(z[on]), 1, 65535).astype(np.uint16)
    colour[on] = rng.integers(140, 230, 3)
    stripes = on & ((u // 6) % 3 == 0)
    colour[stripes] = (colour[stripes] * 0.6).astype(np.uint8)
    holes = rng.random(depth.shape) < 0.02
    depth[holes] = 0
    frame = RGBDFrame(colour, depth, intr, 1.0, 0.0, 0, mounting.vehicle_from_camera())
    return frame, mounting.vehicle_from_camera(), m2c


def write_dataset(root: Path, catalogue: Catalogue, frames: int, seed: int, split: str = "train",
                  width: int = 320, height: int = 240) -> Path:
    """A small BOP-layout dataset of tiny frames with requests perturbed over the envelope."""
    rng = np.random.default_rng(seed)
    types = list(catalogue)
    intr = intrinsics(width, height)
    with DatasetWriter(root, catalogue) as w:
        for i in range(frames):
            ct = types[i % len(types)]
            true = Pose(rng.uniform(1800, 2600), rng.uniform(-300, 300), rng.uniform(-8, 8))
            frame, v_from_c, m2c = render(ct, true, intr, rng)
            expected = Pose(true.depth_mm + rng.uniform(-150, 150), true.offset_mm + rng.uniform(-150, 150),
                            true.yaw_deg + rng.uniform(-8, 8))
            w.add(split, 0, i, frame, v_from_c, [(ct, m2c, 1.0)], FrameRequest(ct.name, expected, 0))
    return root
