"""Pins the sign conventions of shared/spec/dataset-format.md (owned by the lead; do not flip)."""

import numpy as np

from appliance.domain import Pose
from appliance.geometry import (CameraIntrinsics, CameraMounting, carrier_to_vehicle, face_landmarks_model,
                                project_landmarks)


def test_positive_yaw_brings_the_left_end_of_the_face_nearer():
    corners_vehicle = carrier_to_vehicle(Pose(2000.0, 0.0, 10.0)).apply(face_landmarks_model(800, 144))
    tl, tr = corners_vehicle[0], corners_vehicle[1]
    assert tl[1] > 0 > tr[1]          # TL is the left (+y) corner
    assert tl[0] < 2000.0 < tr[0]     # the left end is nearer (smaller x)


def test_left_carrier_appears_left_and_landmark_order():
    intr = CameraIntrinsics(640, 480, 385.0, 385.0, 319.5, 239.5)
    cam_from_vehicle = CameraMounting(z_mm=500.0, pitch_deg=10.0).camera_from_vehicle()
    px = project_landmarks(Pose(1500.0, 200.0, 0.0), 800, 144, cam_from_vehicle, intr)
    tl, tr, br, bl = px
    assert tl[0] < tr[0] and bl[0] < br[0]      # left corners have smaller u
    assert tl[1] < bl[1] and tr[1] < br[1]      # top corners have smaller v
    assert np.mean(px[:, 0]) < intr.cx          # positive offset: left of the image centre
    assert np.all(px[:, 1] > intr.cy)           # camera above a low pallet, pitched down: below centre
