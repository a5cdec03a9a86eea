"""ViewGeometry's partial back-projections agree with the full one (the pose path uses them for speed)."""

from __future__ import annotations

import numpy as np

from appliance.geometry import CameraIntrinsics, CameraMounting
from appliance.pose.face import ViewGeometry

VIEW = ViewGeometry(CameraIntrinsics(848, 480, 421.5, 421.3, 424.7, 239.5),
                    CameraMounting(x_mm=150.0, y_mm=20.0, z_mm=500.0, roll_deg=0.7, pitch_deg=8.0,
                                   yaw_deg=-2.0).vehicle_from_camera())


def test_floor_xy_and_heights_are_the_points_components():
    rng = np.random.default_rng(3)
    u, v = rng.uniform(0, 847, 500), rng.uniform(0, 479, 500)
    z = rng.uniform(500, 4000, 500)
    P = VIEW.points(u, v, z)
    x, y = VIEW.floor_xy(u, v, z)
    np.testing.assert_allclose(x, P[:, 0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(y, P[:, 1], rtol=0, atol=1e-9)
    np.testing.assert_allclose(VIEW.heights(u, v, z), P[:, 2], rtol=0, atol=1e-9)


def test_points_lie_on_the_pixel_rays_at_the_camera_depth():
    u, v, z = np.array([0.0, 424.7, 847.0]), np.array([0.0, 239.5, 479.0]), np.array([1000.0, 2000.0, 3000.0])
    P = VIEW.points(u, v, z)
    cam = (P - VIEW.centre) @ VIEW.vehicle_from_camera.R    # back into the camera frame
    np.testing.assert_allclose(cam[:, 2], z, atol=1e-9)
    k = VIEW.intrinsics
    np.testing.assert_allclose(k.fx * cam[:, 0] / cam[:, 2] + k.cx, u, atol=1e-9)
    np.testing.assert_allclose(k.fy * cam[:, 1] / cam[:, 2] + k.cy, v, atol=1e-9)


def test_homography_on_a_grid_equals_it_point_by_point():
    from appliance.pose.face import apply_h, apply_h_grid, homography

    H = homography(np.array([[600.0, 144.0], [-600.0, 144.0], [-600.0, 0.0], [600.0, 0.0]]),
                   np.array([[210.3, 300.2], [640.8, 290.9], [650.1, 340.7], [205.5, 352.4]]))
    cols, rows = np.arange(200, 660, 3), np.arange(280, 360, 3)
    gx, gy = apply_h_grid(H, cols, rows)
    px, py = apply_h(H, np.tile(cols, rows.size).astype(float), np.repeat(rows, cols.size).astype(float))
    np.testing.assert_allclose(gx, px, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(gy, py, rtol=1e-12, atol=1e-9)


def test_face_points_off_the_map_are_neither_solid_nor_in_a_region():
    # cell_index clips every point off the face map, and a non-finite one (a pixel on the face plane's
    # horizon), onto the maps' empty border: the lookups need no mask of their own
    from appliance.catalogue import load_catalogue
    from appliance.pose.face import face_model

    fm = face_model(load_catalogue().get("euro_pallet"))
    hw, h = fm.width_mm / 2.0, fm.height_mm
    y = np.array([np.nan, np.inf, -np.inf, 1e30, -1e30, hw + 3.0, -hw - 3.0, 0.0, 0.0, 0.0])
    z = np.array([50.0, 50.0, 50.0, 50.0, 50.0, 50.0, 50.0, -3.0, h + 3.0, np.nan])
    cells = fm.cell_index(y, z)
    assert cells.min() >= 0 and cells.max() < fm.solid_dist_mm.size
    assert not fm.solid_at(cells, 0.0).any()
    assert (fm.region_at(cells, 0.0) == -1).all()
    # and a point well inside a solid block is solid
    assert fm.solid(np.array([hw - 50.0]), np.array([h / 2.0]), 0.0).all()


def test_plain_float_versions_equal_the_array_ones():
    from appliance.pose.face import apply_h, apply_h_point, homography

    u, v = np.array([10.0, 424.7, 800.3]), np.array([30.0, 239.5, 470.9])
    normal, rho = np.array([np.cos(0.1), np.sin(0.1)]), 2400.0
    P = VIEW.points(u, v, VIEW.plane_depth(u, v, normal, rho))
    np.testing.assert_allclose(np.array(VIEW.points_on_plane(np.column_stack([u, v]).tolist(), normal, rho)), P,
                               rtol=1e-12, atol=1e-9)
    H = homography(np.array([[600.0, 144.0], [-600.0, 144.0], [-600.0, 0.0], [600.0, 0.0]]),
                   np.array([[210.3, 300.2], [640.8, 290.9], [650.1, 340.7], [205.5, 352.4]]))
    x, y = np.array([600.0, -300.0, 0.0]), np.array([120.0, 20.0, 72.0])
    ex, ey = apply_h(H, x, y)
    got = np.array([apply_h_point(H.tolist(), a, b) for a, b in zip(x.tolist(), y.tolist())])
    np.testing.assert_allclose(got[:, 0], ex, rtol=1e-12)
    np.testing.assert_allclose(got[:, 1], ey, rtol=1e-12)
