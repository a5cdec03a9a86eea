"""Ground truth agrees with the rendered images; determinism; frame categories."""

import numpy as np
import pytest

from appliance.synth.generator import frame_rng, render_sample
from appliance.synth.sampling import sample_scene
from appliance.synth.scene import PERTURBATIONS, SceneOptions

PLAIN = SceneOptions(no_carrier_share=0.0, second_carrier_share=0.0, occlusion_share=0.0, load_share=0.0)


def _depth_tolerance_mm(z: float, fx: float) -> float:
    # 4 sigma of 0.1 px disparity noise plus quantisation (1/32 px) and the 1 mm unit
    per_px = z * z / (fx * 95.0)
    return 4 * 0.1 * per_px + per_px / 32 + 2.0 + 0.01 * z


@pytest.mark.parametrize("name", ["euro_pallet", "industrial_pallet", "gitterbox", "klt_6280"])
def test_depth_at_reference_regions_equals_the_face_depth(catalogue, name):
    ct = catalogue.get(name)
    checked = 0
    for i in range(3):
        spec = sample_scene(frame_rng(7, name, i), catalogue, PLAIN, (640, 480), [name])
        s = render_sample(spec, catalogue)
        assert s.request.target == 0 and s.request.carrier_type == name
        truth = s.carriers[0]
        assert truth.carrier_type.name == name
        assert truth.visible_fraction > 0.99
        lm = s.landmarks_px
        intr = s.frame.intrinsics
        assert lm.shape == (4, 2)
        assert np.all((lm[:, 0] >= 0) & (lm[:, 0] < intr.width) & (lm[:, 1] >= 0) & (lm[:, 1] < intr.height))
        # TL, TR are above BR, BL; left corners have smaller u
        assert lm[0, 0] < lm[1, 0] and lm[3, 0] < lm[2, 0] and lm[0, 1] < lm[3, 1] and lm[1, 1] < lm[2, 1]
        depth = s.frame.depth_mm()
        for region in ct.reference_regions:
            y, zm = region.centre()
            p_cam = truth.model_to_camera.apply(np.array([0.0, y, zm]))
            u, v = np.round(intr.project(p_cam)).astype(int)
            z_face = p_cam[2]
            # the noise-free depth is the face's depth (exact ray cast)
            assert abs(s.true_depth_mm[v, u] - z_face) < max(3.0, 0.004 * z_face), (region.name, i)
            win = depth[v - 1:v + 2, u - 1:u + 2]
            valid = win[win > 0]
            if valid.size:
                assert abs(np.median(valid) - z_face) < _depth_tolerance_mm(z_face, intr.fx), (region.name, i)
                checked += 1
    assert checked >= 2 * len(ct.reference_regions)


def test_same_spec_same_images_and_seed_changes_them(catalogue):
    a = render_sample(sample_scene(frame_rng(3, "train", 5), catalogue), catalogue)
    b = render_sample(sample_scene(frame_rng(3, "train", 5), catalogue), catalogue)
    c = render_sample(sample_scene(frame_rng(4, "train", 5), catalogue), catalogue)
    assert np.array_equal(a.frame.color, b.frame.color) and np.array_equal(a.frame.depth, b.frame.depth)
    assert a.request == b.request
    assert [t.model_to_camera.t.tolist() for t in a.carriers] == [t.model_to_camera.t.tolist() for t in b.carriers]
    assert a.frame.color.shape != c.frame.color.shape or not np.array_equal(a.frame.color, c.frame.color)


def test_occluders_reduce_the_visible_fraction(catalogue):
    opt = SceneOptions(no_carrier_share=0.0, second_carrier_share=0.0, occlusion_share=1.0)
    fractions = []
    for i in range(6):
        spec = sample_scene(frame_rng(11, "occ", i), catalogue, opt, (640, 480))
        if spec.tags["occluded"]:
            s = render_sample(spec, catalogue)
            fractions.append(s.carriers[s.request.target].visible_fraction)
    assert len(fractions) >= 4
    assert all(0.0 <= f <= 1.0 for f in fractions)
    assert sum(f < 0.97 for f in fractions) >= len(fractions) // 2


def test_no_carrier_frames_have_no_target_and_no_carrier_of_that_type(catalogue):
    opt = SceneOptions(no_carrier_share=1.0)
    for i in range(4):
        s = render_sample(sample_scene(frame_rng(5, "none", i), catalogue, opt, (640, 480)), catalogue)
        assert s.request.target is None and s.landmarks_px is None
        assert all(c.carrier_type.name != s.request.carrier_type for c in s.carriers)


def test_second_carrier_beside_the_target(catalogue):
    opt = SceneOptions(no_carrier_share=0.0, second_carrier_share=1.0, occlusion_share=0.0)
    seen = 0
    for i in range(4):
        spec = sample_scene(frame_rng(6, "second", i), catalogue, opt, (640, 480))
        if not spec.tags["second"]:
            continue
        s = render_sample(spec, catalogue)
        tgt = s.carriers[s.request.target]
        others = [c for j, c in enumerate(s.carriers) if j != s.request.target]
        poses = [c.model_to_camera.t for c in others]
        # beside: lateral separation at least half the two widths plus the minimum gap
        for c, t in zip(others, poses):
            vfc = s.vehicle_from_camera
            y_t = vfc.apply(tgt.model_to_camera.t)[1]
            y_o = vfc.apply(t)[1]
            assert abs(y_o - y_t) >= (tgt.carrier_type.face.width_mm + c.carrier_type.face.width_mm) / 2
        seen += bool(others)
    assert seen >= 2


def test_perturbation_classes_and_category_shares(catalogue):
    counts = {"no_carrier": 0, "second": 0, "occluded": 0}
    classes = set()
    n = 150
    for i in range(n):
        spec = sample_scene(frame_rng(9, "shares", i), catalogue)
        cls = spec.tags["perturbation"]
        classes.add(cls)
        for k in counts:
            counts[k] += bool(spec.tags[k])
        if spec.target is not None:
            true = spec.objects[spec.target].placement
            lin, ang = PERTURBATIONS[cls]
            e = spec.expected_world
            assert abs(e.depth_mm - true.depth_mm) <= lin + 1e-9
            assert abs(e.offset_mm - true.offset_mm) <= lin + 1e-9
            assert abs(e.yaw_deg - true.yaw_deg) <= ang + 1e-9
            assert 700 <= true.depth_mm <= 3500 and abs(true.offset_mm) <= 250 and abs(true.yaw_deg) <= 12
    assert classes == set(PERTURBATIONS)
    assert 2 <= counts["no_carrier"] <= 30
    assert 8 <= counts["second"] <= 45
    assert 8 <= counts["occluded"] <= 45


def test_goods_on_a_carrier_do_not_count_as_occlusion(catalogue):
    opt = SceneOptions(no_carrier_share=0.0, second_carrier_share=0.0, occlusion_share=0.0, load_share=1.0)
    spec = sample_scene(frame_rng(2, "goods", 0), catalogue, opt, (640, 480), ["euro_pallet"])
    goods = [o for o in spec.objects if o.attached_to == spec.target]
    assert len(goods) == 1 and goods[0].kind == "load"
    s = render_sample(spec, catalogue)
    assert s.carriers[s.request.target].visible_fraction > 0.99
