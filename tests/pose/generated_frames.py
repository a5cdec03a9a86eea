"""Frames of the product's generator with only the wanted kind of scene, for the pose tests.

A module of its own rather than the conftest: ``from conftest import ...`` finds whichever
test folder's conftest was imported first when several folders are collected together.
"""

from __future__ import annotations


def generated(catalogue, type_name: str, index: int, **opts):
    """One frame of the product's generator with only the wanted kind of scene."""
    from appliance.synth.generator import frame_rng, render_sample
    from appliance.synth.sampling import sample_scene
    from appliance.synth.scene import SceneOptions

    base = dict(no_carrier_share=0.0, second_carrier_share=0.0, occlusion_share=0.0,
                depth_min_mm=900.0, depth_max_mm=1800.0)
    base.update(opts)
    spec = sample_scene(frame_rng(31337, f"pose-tests-{type_name}", index), catalogue, SceneOptions(**base),
                        (640, 480), [type_name])
    return render_sample(spec, catalogue)
