"""``carrier-appliance calibrate``: the board to print, and a whole run through the dataset camera plugin
on a rendered scene with known truth (the snippet it writes loads as configuration)."""

import json

import cv2
import pytest

from appliance.cli import main
from appliance.config import load_config
from appliance.commands.calibrate import TARGETS


def test_board_image_prints_at_the_asked_resolution_and_is_found(tmp_path, capsys):
    out = tmp_path / "board.png"
    assert main(["calibrate", "board", str(out), "--dpi", "100", "--margin-mm", "10"]) == 0
    image = cv2.imread(str(out), cv2.IMREAD_GRAYSCALE)
    px_per_mm = 100 / 25.4
    assert image.shape == (round(560 * px_per_mm) + 2 * round(10 * px_per_mm),
                           round(840 * px_per_mm) + 2 * round(10 * px_per_mm))
    assert "860 x 580 mm" in capsys.readouterr().out
    board = cv2.aruco.CharucoBoard((6, 4), 140.0, 105.0, cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    _, ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(image)
    assert ids is not None and len(ids) == 15


@pytest.fixture(scope="module")
def synthetic_site(tmp_path_factory):
    """A dataset of 6 frames of seed 5's scene and a configuration whose camera replays it."""
    from appliance.commands._calibration_synth import write_calibration_dataset

    root = tmp_path_factory.mktemp("site")
    truth = write_calibration_dataset(root / "set", 5, 6, (848, 480))
    config = root / "site.yaml"
    config.write_text(f"camera:\n  plugin: dataset\n  options: {{path: {root / 'set'}, split: test, loop: false}}\n")
    return root, config, truth


def test_run_writes_a_snippet_that_is_configuration_and_meets_the_targets(synthetic_site, capsys):
    root, config, truth = synthetic_site
    snippet = root / "snippet.yaml"
    board_at = ",".join(f"{v:.3f}" for v in truth["board_at"])
    assert main(["calibrate", "run", "--config", str(config), "--frames", "6", "--board-at", board_at,
                 "--snippet", str(snippet)]) == 0
    out = capsys.readouterr().out
    assert "gravity: none from this camera" in out and "paste into the configuration" in out
    cam = load_config(snippet).camera
    for name in ("x_mm", "y_mm", "z_mm", "roll_deg", "pitch_deg", "yaw_deg"):
        found = getattr(cam.mounting, name)
        assert abs(found - truth["mounting"][name]) <= TARGETS[name], name
    corrected = cam.depth_scale * (1 + truth["depth_scale_error"])
    assert abs(corrected - 1) * 100 <= TARGETS["depth_scale_pct"]


def test_run_refuses_with_one_message_and_writes_no_snippet(synthetic_site, capsys):
    root, config, truth = synthetic_site
    snippet = root / "refused.yaml"
    board_at = ",".join(f"{v:.3f}" for v in truth["board_at"])
    # the board was printed at 140 mm squares; a wrong measurement makes every distance 8 % off
    code = main(["calibrate", "run", "--config", str(config), "--frames", "6", "--board-at", board_at,
                 "--square-mm", "151.2", "--marker-mm", "113.4", "--snippet", str(snippet), "--json"])
    captured = capsys.readouterr()
    assert code == 1 and not snippet.exists()
    answer = json.loads(captured.out)
    assert answer["accepted"] is False and answer["refusals"][0]["check"] == "depth_scale_range"
    assert answer["refusals"][0]["measured"] > answer["refusals"][0]["limit"] == 5.0
    assert captured.err.count("\n") == 1
    assert "calibration refused: " in captured.err and "depth_scale_range: depth correction of" in captured.err


def test_bad_placement_is_named(argument_error):
    assert "is not DEPTH_MM,OFFSET_MM,YAW_DEG" in argument_error(["calibrate", "run", "--board-at", "1500,0"])
    assert "must lie between 300 and 10000" in argument_error(["calibrate", "run", "--board-at", "100,0,0"])
    assert "at least 3" in argument_error(["calibrate", "run", "--board-at", "1500,0,0", "--frames", "2"])


def test_no_board_in_view_is_one_clear_error(synthetic_site, capsys):
    _, config, truth = synthetic_site
    board_at = ",".join(f"{v:.3f}" for v in truth["board_at"])
    assert main(["calibrate", "run", "--config", str(config), "--frames", "3", "--board-at", board_at,
                 "--dictionary", "DICT_6X6_50"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("carrier-appliance calibrate: error: the 6x4 ChArUco board (DICT_6X6_50")


@pytest.fixture(scope="module")
def recorded_site(tmp_path_factory):
    """Seed 5's scene as two .db3 recordings whose accel streams read its gravity: one as mounted, one
    from an IMU turned 3 deg about the camera's x axis; and the truth."""
    from types import SimpleNamespace

    from calibration_parts import rotated_gravity

    from appliance.commands._calibration_synth import scene_for_seed
    from appliance.recording import write_approach_recording
    from appliance.synth.board_scene import render_calibration_frames

    root = tmp_path_factory.mktemp("recorded")
    scene = scene_for_seed(5, (848, 480))
    frames = render_calibration_frames(scene, 6)
    vfc = scene.mounting.vehicle_from_camera()
    configs = {}
    for name, fs in (("level", frames), ("turned", rotated_gravity(frames, 3.0))):
        path = root / f"{name}.db3"
        write_approach_recording(path, [SimpleNamespace(frame=f, vehicle_from_camera=vfc, carriers=[], request=None)
                                        for f in fs])
        configs[name] = root / f"{name}.yaml"
        configs[name].write_text("camera:\n  plugin: realsense-playback\n"
                                 f"  options: {{path: {path}, real_time: false, loop: false}}\n")
    p = scene.placement.pose
    return configs, f"{p.depth_mm:.3f},{p.offset_mm:.3f},{p.yaw_deg:.3f}"


def test_run_on_a_recording_checks_the_floor_against_its_accelerometer(recorded_site, capsys):
    configs, board_at = recorded_site
    assert main(["calibrate", "run", "--config", str(configs["level"]), "--frames", "6", "--board-at", board_at]) == 0
    out = capsys.readouterr().out
    line = next(x for x in out.splitlines() if x.startswith("gravity: "))
    assert line.startswith("gravity: floor normal ") and line.endswith(" deg off the IMU's gravity")
    assert float(line.split()[3]) < 0.2
    code = main(["calibrate", "run", "--config", str(configs["turned"]), "--frames", "6", "--board-at", board_at,
                 "--json"])
    answer = json.loads(capsys.readouterr().out)
    assert code == 1 and [r["check"] for r in answer["refusals"]] == ["gravity"]
    assert answer["refusals"][0]["measured"] == pytest.approx(3.0, abs=0.2)
