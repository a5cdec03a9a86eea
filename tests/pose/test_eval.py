"""``carrier-appliance eval`` end to end on a tiny generated dataset."""

from __future__ import annotations

import json

import pytest

from appliance.cli import main
from appliance.synth.generator import generate

KEYS = {"split", "scene_id", "im_id", "result_code", "valid", "depth_mm", "offset_mm", "yaw_deg", "confidence",
        "latency_ms"}


def test_eval_runs_end_to_end_and_writes_predictions(tmp_path, capsys, catalogue):
    ds = tmp_path / "ds"
    assert generate(ds, 6, seed=123, split="test", resolution=(640, 480), catalogue=catalogue) == 6
    pred = tmp_path / "pred.jsonl"
    summary = tmp_path / "summary.json"
    plots = tmp_path / "plots"
    rc = main(["eval", str(ds), "--detector", "oracle:0.5", "--method", "both", "--predictions", str(pred),
               "--json", str(summary), "--plots", str(plots)])
    assert rc == 0
    out = capsys.readouterr().out
    assert "ORACLE LANDMARKS, not the product" in out
    assert "study (published)" in out and "4.22 / 12.64 / 0.53" in out
    assert "all estimated poses (n)" in out  # the 2-sigma coverage rows, of refused poses too
    lines = [json.loads(x) for x in pred.read_text().splitlines()]
    assert len(lines) == 6
    for rec in lines:
        assert set(rec) == KEYS
        assert isinstance(rec["valid"], bool) and isinstance(rec["result_code"], int)
        if rec["valid"]:
            assert rec["result_code"] == 0 and all(isinstance(rec[k], float) for k in ("depth_mm", "offset_mm", "yaw_deg"))
        else:
            assert rec["depth_mm"] is None and rec["confidence"] is None
    paper = tmp_path / "pred.paper.jsonl"
    assert len(paper.read_text().splitlines()) == 6
    s = json.loads(summary.read_text())
    assert set(s["methods"]) == {"ours", "paper"}
    ours = s["methods"]["ours"]["all"]
    assert ours["frames"] == 6 and 0.0 <= ours["false_valid_rate"] <= 1.0
    assert {"landmarks", "pose", "validity", "total", "pose+validity"} <= set(ours["latency_ms"])
    assert s["methods"]["ours"]["by_image_size"] == {}  # one resolution: nothing to compare
    parts = s["methods"]["ours"]["by_visibility"]  # synth writes visib_fract, which eval reads
    assert parts and set(parts) <= {"visible 0.8-3.0 m", "occluded 0.8-3.0 m"}
    assert (plots / "error_vs_distance.png").stat().st_size > 1000
    assert (plots / "error_vs_yaw.png").stat().st_size > 1000


def test_eval_rejects_a_bad_detector_spec(tmp_path, capsys, catalogue):
    ds = tmp_path / "ds"
    generate(ds, 1, seed=1, split="test", resolution=(640, 480), catalogue=catalogue)
    assert main(["eval", str(ds), "--detector", "oracle:abc"]) == 2
    assert "sigma_px" in capsys.readouterr().err


def test_summary_counts_why_in_envelope_frames_were_refused():
    from appliance.pose.scoring import FrameScore, summarise

    from appliance.domain import Pose

    def frame(valid, failed=(), in_envelope=True, refused_within=None):
        return FrameScore(klass="exact", carrier_type="euro_pallet", bucket="0.8-1.5 m", in_envelope=in_envelope,
                          has_target=True, valid=valid, code="OK" if valid else "LOW_CONFIDENCE",
                          error=Pose(0.0, 0.0, 0.0) if valid else None, within=(True, True, True) if valid else None,
                          failed_checks=failed, refused_within=refused_within)

    s = summarise([frame(True), frame(False, ("yaw_uncertainty", "edges"), refused_within=False),
                   frame(False, ("yaw_uncertainty",), refused_within=True),
                   frame(False, ("edges",), in_envelope=False, refused_within=True)])
    assert s["refused_in_envelope"] == 2
    assert s["refusals_by_check"] == {"yaw_uncertainty": 2, "edges": 1}
    assert s["refusals_by_sole_check"] == {"yaw_uncertainty": 1}
    # one of the two refusals lost a right pose, the other saved a wrong one (out-of-envelope frames do not count)
    assert (s["refused_pose_within"], s["refused_pose_outside"], s["refused_no_pose"]) == (1, 1, 0)
    assert s["availability_ceiling"] == 2 / 3


def test_coverage_counts_the_errors_within_two_sigma_of_valid_results_and_of_every_estimated_pose():
    from appliance.pose.report import coverage_lines
    from appliance.pose.scoring import FrameScore, summarise

    from appliance.domain import Pose

    def frame(valid, error, sigma, carrier_type="euro_pallet"):
        return FrameScore(klass="exact", carrier_type=carrier_type, bucket="0.8-1.5 m", in_envelope=True,
                          has_target=True, valid=valid, code="OK" if valid else "LOW_CONFIDENCE",
                          error=error if valid else None, within=(True, True, True) if valid else None,
                          sigma=sigma if valid else None, estimate_error=error, estimate_sigma=sigma)

    one = Pose(1.0, 1.0, 0.1)
    frames = [frame(True, Pose(1.5, 0.5, 0.05), one), frame(True, Pose(2.5, 0.5, 0.05), one),
              frame(False, Pose(30.0, 3.0, 0.3), one), frame(False, Pose(0.0, 0.0, 0.0), one, "klt_6280")]
    s = summarise(frames)
    assert s["within_2_sigma"] == [0.5, 1.0, 1.0] and s["valid_with_sigma"] == 2
    assert s["within_2_sigma_estimated"] == [0.5, 0.75, 0.75] and s["estimated_with_sigma"] == 4
    lines = coverage_lines({"all": s, "by_type": {"euro_pallet": summarise(frames[:3]),
                                                  "klt_6280": summarise(frames[3:])}})
    assert lines[0].startswith("uncertainty check: % of |error| <= 2 sigma, depth / offset / yaw")
    assert lines[2].split() == ["all", "50.0", "/", "100.0", "/", "100.0", "(2)", "50.0", "/", "75.0", "/", "75.0",
                                "(4)"]
    assert lines[4].split() == ["klt_6280", "-", "100.0", "/", "100.0", "/", "100.0", "(1)"]  # none valid


def test_the_wrong_valid_results_are_named_so_they_can_be_looked_at_again():
    from appliance.domain import Pose
    from appliance.pose.report import false_valid_lines
    from appliance.pose.scoring import FrameScore, summarise

    right = FrameScore(klass="exact", carrier_type="euro_pallet", bucket="0.8-1.5 m", in_envelope=True,
                       has_target=True, valid=True, code="OK", error=Pose(0.2, 0.1, 0.01), within=(True, True, True),
                       ref="test/0/1")
    wrong = FrameScore(klass="0-10 cm", carrier_type="klt_6280", bucket="1.5-2.2 m", in_envelope=True,
                       has_target=True, valid=True, code="OK", error=Pose(-1.9, -0.9, 1.42), within=(True, True, False),
                       sigma=Pose(0.8, 2.3, 0.28), true_depth_mm=1817.0, ref="test/18/76")
    ghost = FrameScore(klass="no carrier", carrier_type="gitterbox", bucket="other depth", in_envelope=False,
                       has_target=False, valid=True, code="OK", ref="test/3/4")
    s = summarise([right, wrong, ghost])
    assert s["false_valid"] == 2 and [f["ref"] for f in s["false_valid_frames"]] == ["test/18/76", "test/3/4"]
    lines = false_valid_lines(s)
    assert lines[0].startswith("valid but wrong: 2 frame(s)")
    assert lines[1] == ("  test/18/76 klt_6280 at 1.82 m, 0-10 cm: -1.9 mm, -0.9 mm, +1.42 deg "
                        "(sigma 0.8 mm, 2.3 mm, 0.28 deg)")
    assert lines[2] == "  test/3/4 gitterbox: valid without a carrier"
    assert false_valid_lines(summarise([right])) == []
    many = summarise([wrong] * 25)
    assert len(false_valid_lines(many)) == 22 and "and 5 more" in false_valid_lines(many)[-1]


def test_availability_per_camera_resolution_on_the_targets_frames(capsys):
    from appliance.domain import Pose
    from appliance.pose.report import print_report
    from appliance.pose.scoring import FrameScore, by_image_size, summarise

    def frame(size, depth, valid):
        return FrameScore(klass="exact", carrier_type="klt_6280", bucket="", in_envelope=True, has_target=True,
                          valid=valid, code="OK" if valid else "LOW_CONFIDENCE", ref_depth_mm=depth, image_size=size,
                          error=Pose(0.1, 0.1, 0.01) if valid else None, within=(True, True, True) if valid else None)

    frames = [frame("1280x720", 2500.0, True), frame("640x480", 2500.0, False), frame("640x480", 1000.0, True),
              frame("848x480", 2900.0, True), frame("640x480", 3400.0, True)]  # beyond the targets' 3.0 m: left out
    sizes = by_image_size(frames)
    assert list(sizes) == ["640x480 0.8-3.0 m", "848x480 0.8-3.0 m", "1280x720 0.8-3.0 m"]  # by pixel count
    assert [v["frames"] for v in sizes.values()] == [2, 1, 1]
    assert sizes["640x480 0.8-3.0 m"]["availability"] == 0.5
    assert by_image_size([f for f in frames if f.image_size == "640x480"]) == {}
    summary = {"dataset": "d", "frames": 5, "methods": {"ours": {
        "landmarks": "onnx", "all": summarise(frames), "by_class": {}, "by_type": {}, "by_depth": {},
        "by_image_size": sizes, "targets": []}}}
    print_report(summary, ["ours"])
    row = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("640x480 0.8-3.0 m"))
    assert row.split()[3:5] == ["2", "50.0%"]


def test_availability_of_visible_and_occluded_targets_on_the_targets_frames(capsys):
    from appliance.domain import Pose
    from appliance.pose.report import print_report
    from appliance.pose.scoring import FrameScore, by_visibility, summarise

    def frame(visible, depth, valid, has_target=True):
        return FrameScore(klass="exact", carrier_type="euro_pallet", bucket="", in_envelope=has_target,
                          has_target=has_target, valid=valid, code="OK" if valid else "LOW_CONFIDENCE",
                          ref_depth_mm=depth, visible_fraction=visible,
                          error=Pose(0.1, 0.1, 0.01) if valid else None, within=(True, True, True) if valid else None)

    frames = [frame(1.0, 1200.0, True), frame(0.9, 2500.0, False), frame(0.95, 2000.0, True),
              frame(0.4, 1500.0, False), frame(0.89, 1000.0, True),
              frame(1.0, 3300.0, True),                            # beyond the targets' 3.0 m: left out
              frame(float("nan"), 2000.0, False, has_target=False)]  # no carrier: no visibility
    parts = by_visibility(frames)
    assert list(parts) == ["visible 0.8-3.0 m", "occluded 0.8-3.0 m"]
    assert [v["frames"] for v in parts.values()] == [3, 2]
    assert parts["visible 0.8-3.0 m"]["availability"] == 2 / 3 and parts["occluded 0.8-3.0 m"]["availability"] == 0.5
    assert by_visibility([frame(float("nan"), 1200.0, True)]) == {}  # a dataset without visib_fract
    summary = {"dataset": "d", "frames": 7, "methods": {"ours": {
        "landmarks": "onnx", "all": summarise(frames), "by_class": {}, "by_type": {}, "by_depth": {},
        "by_image_size": {}, "by_visibility": parts, "targets": []}}}
    print_report(summary, ["ours"])
    row = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("occluded 0.8-3.0 m"))
    assert row.split()[3:5] == ["2", "50.0%"]


def test_eval_sweep_rejudges_the_same_estimates(tmp_path, capsys, catalogue):
    ds = tmp_path / "ds"
    generate(ds, 8, seed=321, split="test", resolution=(640, 480), catalogue=catalogue)
    summary = tmp_path / "summary.json"
    rc = main(["eval", str(ds), "--detector", "oracle:0.3", "--method", "ours", "--json", str(summary),
               "--sweep", "min_landmark_confidence=0.5,1.01"])
    assert rc == 2  # 1.01 is above the setting's limit of 1: refused before any frame is run
    assert "min_landmark_confidence" in capsys.readouterr().err

    calibrated = tmp_path / "calibrated.yaml"  # the generated frames have no depth bias
    calibrated.write_text("pose: {depth_scale_sigma: 0.0015, disparity_offset_sigma_px: 0}\n")
    rc = main(["eval", str(ds), "--detector", "oracle:0.3", "--method", "ours", "--json", str(summary),
               "--config", str(calibrated), "--sweep", "validity.uncertainty_sigmas=3,0"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "sweep of validity.uncertainty_sigmas" in out
    s = json.loads(summary.read_text())
    sweep = s["sweep"]
    assert sweep["setting"] == "uncertainty_sigmas" and sweep["current"] == 3.0
    same, none = sweep["values"]["3"], sweep["values"]["0"]
    # the configured value judges exactly as the run itself did (frames at 0.8-3.0 m)
    availability = [t for t in s["methods"]["ours"]["targets"] if t["target"].startswith("availability")][0]
    assert availability["measured"] == f"{same['availability']:.2%} (estimator ceiling {same['availability_ceiling']:.2%})"
    assert same["valid"] > 0
    # zero sigmas: no uncertainty check can refuse, so at least as many frames pass
    assert none["valid"] >= same["valid"]
    assert not any(k.endswith("_uncertainty") for k in none["refusals_by_check"])
    # the ceiling depends on the estimates only, not on how they are judged
    assert none["availability_ceiling"] == same["availability_ceiling"]
    assert same["refused_pose_within"] + same["refused_pose_outside"] + same["refused_no_pose"] \
        == same["refused_in_envelope"]


def test_eval_sweep_names_an_unknown_setting(tmp_path, capsys, catalogue):
    ds = tmp_path / "ds"
    generate(ds, 1, seed=1, split="test", resolution=(640, 480), catalogue=catalogue)
    assert main(["eval", str(ds), "--detector", "oracle", "--sweep", "no_such_thing=1"]) == 2
    err = capsys.readouterr().err
    assert "no_such_thing" in err and "uncertainty_sigmas" in err


def test_eval_sweep_needs_our_method(tmp_path, capsys, catalogue):
    ds = tmp_path / "ds"
    generate(ds, 1, seed=1, split="test", resolution=(640, 480), catalogue=catalogue)
    assert main(["eval", str(ds), "--detector", "oracle", "--method", "paper", "--sweep", "uncertainty_sigmas=2"]) == 2
    assert "--method ours or both" in capsys.readouterr().err


def test_eval_refuses_a_limit_below_one(tmp_path, argument_error, catalogue):
    ds = tmp_path / "ds"
    generate(ds, 1, seed=1, split="test", resolution=(640, 480), catalogue=catalogue)
    for limit in ("0", "-1"):  # as slices, these scored every frame and all but the last
        assert "--limit" in argument_error(["eval", str(ds), "--detector", "oracle", "--limit", limit])


def test_eval_that_scores_no_frame_fails_and_says_why(tmp_path, capsys, catalogue):
    ds = tmp_path / "ds"
    generate(ds, 2, seed=1, split="test", resolution=(640, 480), catalogue=catalogue)
    (ds / "test" / "000000" / "scene_request.json").unlink()
    assert main(["eval", str(ds), "--detector", "oracle", "--method", "ours"]) == 2
    captured = capsys.readouterr()
    assert "none of the 2 frames has a scene_request.json entry" in captured.err
    assert "frames" not in captured.out  # no table of nothing


def test_eval_names_the_frame_of_a_bad_expected_pose(tmp_path, capsys, catalogue):
    ds = tmp_path / "ds"
    generate(ds, 1, seed=1, split="test", resolution=(640, 480), catalogue=catalogue)
    path = ds / "test" / "000000" / "scene_request.json"
    path.write_text(path.read_text().replace('"depth_mm": ', '"depth_mm": NaN, "was": ', 1))
    assert main(["eval", str(ds), "--detector", "oracle", "--method", "ours"]) == 2
    assert f"{path}: 0.expected.depth_mm: nan is not a finite number" in capsys.readouterr().err


def test_eval_checks_its_output_paths_before_the_run(tmp_path, capsys, catalogue):
    ds = tmp_path / "ds"
    generate(ds, 1, seed=1, split="test", resolution=(640, 480), catalogue=catalogue)
    a_file = tmp_path / "passwd"
    a_file.write_text("x")
    for option, path, message in (("--plots", a_file, "exists and is not a folder"), ("--json", tmp_path, "is a folder"),
                                  ("--predictions", tmp_path, "is a folder"),
                                  ("--json", a_file / "x.json", "cannot make folder")):
        assert main(["eval", str(ds), "--detector", "oracle", "--method", "ours", option, str(path)]) == 2
        captured = capsys.readouterr()
        assert f"{option} {path}: {message}" in captured.err and captured.out == ""  # refused before any frame
    assert a_file.read_text() == "x"
    # a missing folder of an output file is made, as for --predictions
    summary = tmp_path / "new" / "summary.json"
    assert main(["eval", str(ds), "--detector", "oracle", "--method", "ours", "--json", str(summary)]) == 0
    assert json.loads(summary.read_text())["frames"] == 1


def test_eval_names_an_oracle_option_out_of_its_limits(tmp_path, capsys, catalogue):
    ds = tmp_path / "ds"
    generate(ds, 1, seed=1, split="test", resolution=(640, 480), catalogue=catalogue)
    assert main(["eval", str(ds), "--detector", "oracle:-3"]) == 2
    err = capsys.readouterr().err
    assert "--detector 'oracle:-3': sigma_px -3.0: Input should be greater than or equal to 0" in err
    assert "validation error" not in err and "pydantic" not in err


def test_rows_per_variant_family_and_look_of_the_targets(tmp_path, capsys):
    """synth records the target's variant family and the scene's look; eval gives each its own row, the
    held-out-appearance rows (a split made with --only-family has one family row)."""
    from appliance.pose.scoring import FrameScore, by_appearance

    ds, summary = tmp_path / "wide", tmp_path / "summary.json"
    assert main(["synth", str(ds), "--frames", "4", "--seed", "11", "--split", "test", "--resolution", "640x480",
                 "--only-family", "old_model", "--types", "euro_pallet"]) == 0
    calibrated = tmp_path / "calibrated.yaml"
    calibrated.write_text("pose: {depth_scale_sigma: 0.02}\n")  # the split draws a depth bias
    assert main(["eval", str(ds), "--detector", "oracle:0.3", "--method", "ours", "--json", str(summary),
                 "--config", str(calibrated)]) == 0
    rows = json.loads(summary.read_text())["methods"]["ours"]["by_appearance"]
    families = [k for k in rows if k.startswith("family ")]
    assert families == ["family old_model 0.8-3.0 m"] and any(k.startswith("look ") for k in rows)
    assert sum(rows[k]["frames"] for k in families) == sum(rows[k]["frames"] for k in rows if k.startswith("look "))
    assert "family old_model 0.8-3.0 m" in capsys.readouterr().out

    def frame(appearance, depth):
        return FrameScore(klass="exact", carrier_type="euro_pallet", bucket="", in_envelope=True, has_target=True,
                          valid=False, code="LOW_CONFIDENCE", ref_depth_mm=depth, appearance=appearance)

    assert by_appearance([frame((), 1500.0)]) == {}  # a dataset that names no appearance
    parts = by_appearance([frame(("family a", "look dark"), 1500.0), frame(("family a",), 3500.0)])
    assert {k: v["frames"] for k, v in parts.items()} == {"family a 0.8-3.0 m": 1, "look dark 0.8-3.0 m": 1}


def test_rows_per_carrier_type_of_the_targets():
    """The per-type availability target is on the 0.8-3.0 m frames: a far frame leaves the type's target row."""
    from appliance.domain import Pose
    from appliance.pose.scoring import FrameScore, by_type_in_targets

    def frame(carrier_type, depth, valid):
        return FrameScore(klass="exact", carrier_type=carrier_type, bucket="", in_envelope=True, has_target=True,
                          valid=valid, code="OK" if valid else "LOW_CONFIDENCE", ref_depth_mm=depth,
                          error=Pose(0.0, 0.0, 0.0) if valid else None, within=(True, True, True) if valid else None)

    rows = by_type_in_targets([frame("klt_6280", 1500.0, True), frame("klt_6280", 3400.0, False),
                               frame("euro_pallet", 2900.0, False)])
    assert list(rows) == ["euro_pallet 0.8-3.0 m", "klt_6280 0.8-3.0 m"]
    assert rows["klt_6280 0.8-3.0 m"]["frames"] == 1 and rows["klt_6280 0.8-3.0 m"]["availability"] == 1.0
    assert rows["euro_pallet 0.8-3.0 m"]["availability"] == 0.0


def test_eval_says_up_front_when_the_settings_are_an_uncalibrated_camera(tmp_path, capsys, catalogue):
    ds = tmp_path / "ds"
    assert generate(ds, 2, seed=7, split="test", resolution=(640, 480), catalogue=catalogue) == 2
    assert main(["eval", str(ds), "--detector", "oracle:0.5", "--method", "ours"]) == 0
    first = capsys.readouterr().out.splitlines()[0]
    assert first.startswith("note: pose.depth_scale_sigma 0.01 ") and "no result can be VALID" in first
    calibrated = tmp_path / "cal.yaml"
    calibrated.write_text("pose: {depth_scale_sigma: 0.0015}\n")
    assert main(["eval", str(ds), "--detector", "oracle:0.5", "--method", "ours", "--config", str(calibrated)]) == 0
    assert "no result can be VALID" not in capsys.readouterr().out


def test_targets_are_issue_19s_availability_targets():
    """Overall >= 85 %, every type >= 70 %, 0.8-1.5 m >= 98 % and >= 90 % of the estimator's ceiling."""
    from appliance.domain import Pose
    from appliance.pose.scoring import FrameScore, targets

    def frame(carrier_type, bucket, depth, valid):  # a refused frame's computed pose was within tolerance
        return FrameScore(klass="exact", carrier_type=carrier_type, bucket=bucket, in_envelope=True, has_target=True,
                          valid=valid, code="OK" if valid else "LOW_CONFIDENCE", ref_depth_mm=depth,
                          error=Pose(0.0, 0.0, 0.0) if valid else None, within=(True, True, True) if valid else None,
                          refused_within=None if valid else True)

    scores = [frame("euro_pallet", "0.8-1.5 m", 1000.0, True)] * 8 + [frame("klt_6280", "1.5-2.2 m", 2000.0, False)] \
        * 2 + [frame("klt_6280", "1.5-2.2 m", 2000.0, True)] * 2
    got = {t: (ok, measured) for t, ok, measured in targets(scores)}
    assert got["availability >= 85 %"] == (False, "83.33% (estimator ceiling 100.00%)")  # 10 of 12 valid
    assert got["every carrier type >= 70 %"] == (False, "lowest klt_6280 50.00%")
    assert got["availability at 0.8-1.5 m >= 98 %"] == (True, "100.00%")
    assert got["availability >= 90 % of the estimator's ceiling"] == (False, "83.3%")
