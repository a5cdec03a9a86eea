"""Typed configuration: defaults, problems named by file, line and key path, the CLI and the docs."""

from __future__ import annotations

import json
import re
import textwrap
import time
import typing
from pathlib import Path

import pydantic
import pytest
from pydantic import BaseModel, ConfigDict, Field

from appliance import registry
from appliance.catalogue import DEFAULT_CATALOGUE_DIR
from appliance.cli import main as cli_main
from appliance.config import (DEFAULT_MODEL_PATH, DEFAULT_STATE_DIR, AppConfig, ConfigError, config_to_yaml,
                              default_config, load_config)
from appliance.domain import Pose
from appliance.geometry import CameraMounting
from appliance.pose.validity import within_envelope

REPO = Path(__file__).resolve().parent.parent
EXAMPLE = REPO / "config" / "carrier-appliance.example.yaml"


# Small plugin classes with real Options models, registered under the in-tree keys, so the
# configuration logic is tested independently of the real plugins (tested below when present).
class _Opts(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class SampleCamera:
    class Options(_Opts):
        fps: int = Field(30, gt=0, le=90, description="Frames per second.")
        serial: str = Field("", description="Device serial number.")


class SampleLink:
    class Options(_Opts):
        host: str = Field("127.0.0.1", description="PLC address.")
        port: int = Field(502, ge=1, le=65535, description="TCP port.")


class SampleDetector:
    class Options(_Opts):
        model_path: Path = Field(Path("/nowhere.onnx"), description="Model file.")
        threads: int = Field(1, ge=1, description="Inference threads.")


class NoOptionsPlugin:
    pass


@pytest.fixture
def plugins(monkeypatch):
    here = __name__
    monkeypatch.setitem(registry.IN_TREE, "cameras", {"synthetic": f"{here}:SampleCamera",
                                                      "realsense": f"{here}:SampleCamera",
                                                      "nooptions": f"{here}:NoOptionsPlugin",
                                                      "missingdep": "cfg_missing_dep_plugin:Camera",
                                                      "notinstalled": "plugins.cameras.no_such_module:Camera"})
    monkeypatch.setitem(registry.IN_TREE, "plc", {"modbus": f"{here}:SampleLink", "opcua": f"{here}:SampleLink"})
    monkeypatch.setitem(registry.IN_TREE, "detectors", {"onnx": f"{here}:SampleDetector"})


def write(tmp_path: Path, text: str, name: str = "c.yaml") -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text).lstrip("\n"), encoding="utf-8")
    return path


def problems_of(path: Path) -> list[str]:
    with pytest.raises(ConfigError) as info:
        load_config(path)
    return info.value.problems


def only_problem(path: Path) -> str:
    problems = problems_of(path)
    assert len(problems) == 1, problems
    return problems[0]


def test_empty_file_and_no_file_give_the_defaults(plugins, tmp_path, monkeypatch):
    monkeypatch.delenv("STATE_DIRECTORY", raising=False)
    cfg = load_config(write(tmp_path, ""))
    assert cfg == default_config() == load_config(None)
    assert cfg.camera.plugin == "synthetic" and cfg.plc.plugin == "modbus" and cfg.detector.plugin == "onnx"
    assert cfg.camera.options == SampleCamera.Options()
    assert cfg.plc.options.port == 502
    assert cfg.detector.model_path == DEFAULT_MODEL_PATH
    assert cfg.catalogue_dir == DEFAULT_CATALOGUE_DIR
    assert (cfg.envelope.depth_mm, cfg.envelope.offset_mm, cfg.envelope.yaw_deg) == (200, 200, 10)
    wr = cfg.working_range
    assert (wr.min_depth_mm, wr.max_depth_mm, wr.max_abs_offset_mm, wr.max_abs_yaw_deg) == (500, 4000, 1000, 30)
    assert cfg.diagnostics.http.host == "127.0.0.1"
    assert cfg.diagnostics.state_dir == DEFAULT_STATE_DIR
    assert cfg.diagnostics.images_dir() == DEFAULT_STATE_DIR / "images"


def test_sections_left_empty_mean_defaults(plugins, tmp_path):
    cfg = load_config(write(tmp_path, "camera:\nplc:\n  options:\ndiagnostics:\n  http:\n"))
    assert cfg == default_config()


def test_a_full_file_is_read(plugins, tmp_path):
    path = write(tmp_path, """
        camera:
          plugin: realsense
          options: {fps: 15, serial: "123456"}
          mounting: {x_mm: 850, y_mm: -20, z_mm: 410, roll_deg: 0.5, pitch_deg: 12, yaw_deg: -1.5}
        plc:
          plugin: opcua
          options: {port: 4840}
        detector:
          model_path: models/retrained.onnx
        catalogue_dir: types
        envelope: {depth_mm: 250, yaw_deg: 12, roi_margin_mm: 50}
        working_range: {max_depth_mm: 3500}
        pose: {plane_ransac_iterations: 128, pnp_cross_check: false}
        validity: {min_landmark_confidence: 0.7}
        timeouts: {camera_frame_timeout_ms: 500}
        diagnostics:
          log_level: DEBUG
          images: {enabled: true, directory: /tmp/img, keep_last: 10}
          http: {enabled: true, host: 0.0.0.0, port: 8089, token_file: web-token, commissioning: true}
          result_log: {enabled: true, file_size_kib: 64, keep_files: 3}
          prometheus: {enabled: true}
          state_dir: state
        """)
    cfg = load_config(path)
    assert cfg.camera.plugin == "realsense" and cfg.camera.options.fps == 15 and cfg.camera.options.serial == "123456"
    assert cfg.camera.mounting.to_camera_mounting() == CameraMounting(850, -20, 410, 0.5, 12, -1.5)
    assert cfg.camera.mounting.vehicle_from_camera().t.tolist() == [850, -20, 410]
    assert cfg.plc.plugin == "opcua" and cfg.plc.options.port == 4840
    assert cfg.detector.model_path == tmp_path / "models" / "retrained.onnx"  # relative to the file
    assert cfg.catalogue_dir == tmp_path / "types"
    assert cfg.envelope.depth_mm == 250 and cfg.envelope.offset_mm == 200 and cfg.envelope.roi_margin_mm == 50
    assert cfg.working_range.max_depth_mm == 3500
    assert cfg.pose.plane_ransac_iterations == 128 and cfg.pose.pnp_cross_check is False
    assert cfg.validity.min_landmark_confidence == 0.7
    assert cfg.timeouts.camera_frame_timeout_ms == 500
    assert cfg.diagnostics.log_level == "debug"
    assert cfg.diagnostics.images_dir() == Path("/tmp/img")
    assert cfg.diagnostics.state_dir == tmp_path / "state"
    assert cfg.diagnostics.http.token_file == tmp_path / "web-token" and cfg.diagnostics.http.commissioning
    assert cfg.diagnostics.result_log_path() == tmp_path / "state" / "results.jsonl"
    with pytest.raises(pydantic.ValidationError):
        cfg.envelope.depth_mm = 1  # frozen


def test_plc_handshake_section(plugins, tmp_path):
    cfg = load_config(write(tmp_path, "plc:\n  handshake: {request_timeout_ms: 800, watchdog_ms: 3000}\n"))
    assert cfg.plc.handshake.request_timeout_ms == 800 and cfg.plc.handshake.watchdog_ms == 3000
    assert default_config().plc.handshake.request_timeout_ms == 500  # docs/plc-interface.md
    path = write(tmp_path, "plc:\n  handshake:\n    working_range: {max_depth_mm: 9000}\n")
    assert only_problem(path) == f"{path}:3: plc.handshake.working_range: unknown key (not allowed here)"


def test_detector_model_path_reaches_the_plugin_options(plugins, tmp_path):
    cfg = load_config(write(tmp_path, "detector:\n  model_path: m/x.onnx\n  options: {threads: 2}\n"))
    assert cfg.detector.options.model_path == cfg.detector.model_path == tmp_path / "m" / "x.onnx"
    assert default_config().detector.options.model_path == DEFAULT_MODEL_PATH
    path = write(tmp_path, "detector:\n  options:\n    model_path: y.onnx\n")
    assert only_problem(path) == f"{path}:3: detector.options.model_path: set the model file at detector.model_path"


def test_state_directory_comes_from_systemd(plugins, monkeypatch):
    monkeypatch.setenv("STATE_DIRECTORY", "/var/lib/other:/var/lib/second")
    assert default_config().diagnostics.state_dir == Path("/var/lib/other")


def test_unknown_key_names_key_path_and_line(plugins, tmp_path):
    path = write(tmp_path, """
        camera:
          mounting:
            z_mm: 400
            hieght_mm: 3
        """)
    assert only_problem(path) == f"{path}:4: camera.mounting.hieght_mm: unknown key (not allowed here)"
    path = write(tmp_path, "envelope: {}\nenvelop: {}\n")
    assert only_problem(path) == f"{path}:2: envelop: unknown key (not allowed here)"


def test_wrong_type_names_key_path_and_line(plugins, tmp_path):
    path = write(tmp_path, """
        timeouts:
          camera_open_timeout_ms: 1000
          camera_frame_timeout_ms: soon
        """)
    problem = only_problem(path)
    assert problem.startswith(f"{path}:3: timeouts.camera_frame_timeout_ms: ")
    assert "integer" in problem
    path = write(tmp_path, "camera:\n  mounting: [1, 2]\n")
    assert only_problem(path).startswith(f"{path}:2: camera.mounting: ")


def test_out_of_range_and_not_finite_values(plugins, tmp_path):
    path = write(tmp_path, "envelope:\n  yaw_deg: .nan\n  depth_mm: -3\nworking_range: {min_depth_mm: 5000}\n")
    problems = problems_of(path)
    assert problems[0].startswith(f"{path}:2: envelope.yaw_deg: ") and "finite" in problems[0]
    assert problems[1].startswith(f"{path}:3: envelope.depth_mm: ") and "greater than 0" in problems[1]
    assert problems[2] == f"{path}:4: working_range: min_depth_mm (5000) must be below max_depth_mm (4000)"
    path = write(tmp_path, "plc:\n  handshake: {heartbeat_ms: .nan}\n")  # in every model, whatever its settings
    assert only_problem(path) == f"{path}:2: plc.handshake.heartbeat_ms: expected a finite number, got nan"


def test_numbers_are_numbers_not_yes_no_or_quoted(plugins, tmp_path):
    # pydantic would read `true` as 1, "300" as 300.0 and "yes" as true: in a YAML file each is a mistake.
    path = write(tmp_path, """
        camera:
          mounting: {z_mm: "300"}
        plc:
          options: {port: true}
          handshake: {request_timeout_ms: false, watchdog_ms: -5}
        timeouts: {camera_open_timeout_ms: true, camera_frame_timeout_ms: soon}
        diagnostics:
          http: {port: "8080", enabled: "yes"}
          images: {enabled: 1}
        """)
    assert problems_of(path) == [
        f"{path}:2: camera.mounting.z_mm: expected a number, got the string '300' (write numbers without quotes)",
        f"{path}:4: plc.options.port: expected an integer, got true (a yes/no value)",
        f"{path}:5: plc.handshake.request_timeout_ms: expected a number, got false (a yes/no value)",
        f"{path}:5: plc.handshake.watchdog_ms: Input should be greater than 0",
        f"{path}:6: timeouts.camera_open_timeout_ms: expected an integer, got true (a yes/no value)",
        f"{path}:6: timeouts.camera_frame_timeout_ms: Input should be a valid integer, unable to parse string as "
        f"an integer",
        f"{path}:8: diagnostics.http.enabled: expected true or false, got the string 'yes'",
        f"{path}:8: diagnostics.http.port: expected an integer, got the string '8080' (write numbers without quotes)",
        f"{path}:9: diagnostics.images.enabled: expected true or false, got 1 (a number)",
    ]
    cfg = load_config(write(tmp_path, "camera: {mounting: {z_mm: 300, x_mm: 10.5}}\nplc: {options: {port: 1502}}\n"))
    assert cfg.camera.mounting.z_mm == 300 and cfg.plc.options.port == 1502


def test_state_dir_that_is_not_a_folder(plugins, tmp_path):
    (tmp_path / "file").write_text("")
    path = write(tmp_path, "diagnostics: {state_dir: file, images: {enabled: true}}\n")
    assert only_problem(path) == f"{path}:1: diagnostics.state_dir: {tmp_path / 'file'} exists and is not a folder"
    path = write(tmp_path, "diagnostics: {state_dir: file/sub}\n")
    assert only_problem(path) == f"{path}:1: diagnostics.state_dir: {tmp_path / 'file'} is not a folder"
    (tmp_path / "state").mkdir()
    (tmp_path / "state" / "images").write_text("")
    path = write(tmp_path, "diagnostics:\n  state_dir: state\n  images: {enabled: true}\n")
    assert only_problem(path) == (f"{path}:2: diagnostics.state_dir: annotated images cannot be written to "
                                  f"{tmp_path / 'state' / 'images'}: {tmp_path / 'state' / 'images'} exists and "
                                  f"is not a folder")
    path = write(tmp_path, "diagnostics:\n  state_dir: state\n  images: {enabled: true, directory: file}\n")
    assert only_problem(path).startswith(f"{path}:3: diagnostics.images.directory: annotated images cannot be ")
    # a folder that does not exist yet is created at start
    cfg = load_config(write(tmp_path, "diagnostics: {state_dir: new/state, images: {enabled: true}}\n"))
    assert cfg.diagnostics.images_dir() == tmp_path / "new" / "state" / "images"


def test_recursive_yaml_alias_and_deep_nesting_are_named(plugins, tmp_path):
    path = write(tmp_path, "camera: {}\nloop: &a [*a]\n")
    assert only_problem(path) == f"{path}:2: loop[0]: recursive YAML alias (an anchor used inside itself)"
    path = write(tmp_path, "envelope: &e {depth_mm: 100, self: *e}\n")
    assert only_problem(path) == f"{path}:1: envelope.self: recursive YAML alias (an anchor used inside itself)"
    cfg = load_config(write(tmp_path, "envelope: &e {depth_mm: 150}\nplc: {}\n"))  # an alias used once is fine
    assert cfg.envelope.depth_mm == 150
    path = write(tmp_path, "a: " + "[" * 3000 + "]" * 3000 + "\n")
    assert only_problem(path) == f"{path}: YAML nested too deeply to read"


def test_nested_aliases_are_read_in_linear_time(plugins, tmp_path):
    # nine levels of ten aliases each stand for 10^9 values: walking each use again never ended
    text = "a0: &a0 [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]\n" + "".join(
        f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 10)}]\n" for i in range(1, 9))
    path = write(tmp_path, text + "camera: {plugin: synthetic}\n")
    started = time.monotonic()
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert time.monotonic() - started < 5
    assert f"{path}:9: a8: unknown key (not allowed here)" in err.value.problems


def test_bad_plugin_option_names_options_path_and_line(plugins, tmp_path):
    path = write(tmp_path, """
        camera:
          plugin: synthetic
          options:
            serial: "1"
            fps: 500
            exposure_us: 100
        """)
    problems = problems_of(path)
    assert problems[0].startswith(f"{path}:5: camera.options.fps: ") and "90" in problems[0]
    assert problems[1] == f"{path}:6: camera.options.exposure_us: unknown key (not allowed here)"
    path = write(tmp_path, "plc:\n  plugin: opcua\n  options: {port: 0}\n")
    assert only_problem(path).startswith(f"{path}:3: plc.options.port: ")


def test_unknown_plugin_lists_the_available_ones(plugins, tmp_path):
    path = write(tmp_path, "detector: {}\ncamera:\n  plugin: kinect\n  options: {fps: 1}\n")
    problem = only_problem(path)  # the options of an unknown plugin cannot be judged: one problem
    assert problem.startswith(f"{path}:3: camera.plugin: no cameras plugin 'kinect'; available: ")
    assert "synthetic" in problem and "realsense" in problem


def test_plugin_that_cannot_be_imported_says_which_and_why(plugins, tmp_path, monkeypatch):
    (tmp_path / "cfg_missing_dep_plugin.py").write_text("import cfg_not_installed_pkg\nclass Camera: pass\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    path = write(tmp_path, "camera:\n  plugin: missingdep\n")
    problem = only_problem(path)
    assert problem.startswith(f"{path}:2: camera.plugin: cameras plugin 'missingdep' ")
    assert "cfg_not_installed_pkg" in problem and "not installed" in problem
    path = write(tmp_path, "camera:\n  plugin: notinstalled\n")
    assert only_problem(path) == (f"{path}:2: camera.plugin: cameras plugin 'notinstalled': its module "
                                  f"plugins.cameras.no_such_module is not part of this installation")
    path = write(tmp_path, "camera:\n  plugin: nooptions\n")
    assert "has no pydantic `Options` model" in only_problem(path)


def test_yaml_syntax_error_names_line_and_key_path(plugins, tmp_path):
    path = write(tmp_path, """
        camera:
          mounting:
            x_mm: 10
            y_mm: : 3
        """)
    problem = only_problem(path)
    assert problem.startswith(f"{path}:4: camera.mounting.y_mm: YAML syntax error: ")
    path = write(tmp_path, "plc:\n  options: {port: 502\ncamera: {}\n")
    problem = only_problem(path)
    assert re.match(rf"{re.escape(str(path))}:3: plc\.options(\.port)?: YAML syntax error: .*started at line 2", problem)


def test_repeated_key_is_an_error(plugins, tmp_path):
    path = write(tmp_path, "envelope:\n  depth_mm: 100\n  depth_mm: 300\n")
    assert only_problem(path) == f"{path}:3: envelope.depth_mm: key repeated (first at line 2)"


def test_every_problem_is_reported_at_once_in_file_order(plugins, tmp_path):
    path = write(tmp_path, """
        camera: {mounting: {z_mm: high}}
        plc: {options: {port: seventy}}
        diagnostics:
          log_level: loud
          http: {host: localhost}
        surprise: 1
        """)
    problems = problems_of(path)
    lines = [int(p.split(":")[1]) for p in problems]
    assert lines == sorted(lines) and set(lines) == {1, 2, 4, 5, 6}
    assert any("diagnostics.http.host: 'localhost' is not an IP address" in p for p in problems)


def test_metrics_need_the_status_endpoint(plugins, tmp_path):
    path = write(tmp_path, "diagnostics:\n  prometheus: {enabled: true}\n")
    assert "prometheus.enabled needs http.enabled" in only_problem(path)


def test_unreadable_file_and_non_mapping(plugins, tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "absent.yaml")
    assert only_problem(write(tmp_path, "- a\n- b\n")).startswith(f"{tmp_path / 'c.yaml'}:1: configuration must be a mapping")


def test_working_range_and_envelope_decisions(plugins):
    cfg = default_config()
    wr, env = cfg.working_range, cfg.envelope
    assert wr.problem(Pose(1500, -300, 5)) is None
    assert "finite" in wr.problem(Pose(float("nan"), 0, 0))
    assert "depth" in wr.problem(Pose(400, 0, 0)) and "depth" in wr.problem(Pose(4001, 0, 0))
    assert "offset" in wr.problem(Pose(1500, -1001, 0))
    assert "yaw" in wr.problem(Pose(1500, 0, 31))
    expected = Pose(2000, 0, 0)
    assert within_envelope(Pose(2200, -200, 10), expected, env)
    assert not within_envelope(Pose(2201, 0, 0), expected, env)
    assert not within_envelope(Pose(2000, 0, -10.5), expected, env)
    assert within_envelope(Pose(2000, 0, -178), Pose(2000, 0, 175), env)  # yaw difference wraps


def test_defaults_round_trip_through_yaml(plugins, tmp_path):
    cfg = default_config()
    text = config_to_yaml(cfg)
    assert load_config(write(tmp_path, text)) == cfg


def _all_models() -> list[type[BaseModel]]:
    seen: list[type[BaseModel]] = []

    def walk(model: type[BaseModel]) -> None:
        if model in seen:
            return
        seen.append(model)
        for field in model.model_fields.values():
            for t in [field.annotation, *typing.get_args(field.annotation)]:
                if isinstance(t, type) and issubclass(t, BaseModel):
                    walk(t)
    walk(AppConfig)
    return seen


UNITLESS = {"plugin", "options", "enabled", "host", "port", "keep_last", "keep_files", "log_level", "plane_ransac_iterations",
            "plane_max_points", "edge_refinement", "pnp_cross_check", "random_seed", "min_landmark_confidence",
            "min_inlier_share", "min_depth_coverage", "depth_scale", "frames_per_request"}
UNIT_SUFFIXES = ("_mm", "_deg", "_ms", "_s", "_px", "_pct", "_kib", "_path", "_dir", "directory")


def test_every_field_has_a_description_and_numbers_carry_units():
    for model in _all_models():
        for name, field in model.model_fields.items():
            assert field.description, f"{model.__name__}.{name} has no description"
            # units are checked on this module's models; counts/ratios of other owners' models vary
            if model.__module__ == "appliance.config" and field.annotation in (int, float) and name not in UNITLESS:
                assert name.endswith(UNIT_SUFFIXES), f"{model.__name__}.{name}: no unit in the name"
        assert model.model_config.get("extra") == "forbid" and model.model_config.get("frozen"), model


def test_example_file_spells_out_the_defaults(plugins):
    assert load_config(EXAMPLE) == default_config()


def _shipped_plugins_problem() -> str | None:
    for kind, keys in (("cameras", ["synthetic"]), ("plc", ["modbus"]), ("detectors", ["onnx"])):
        for key in keys:
            try:
                registry.load(kind, key).Options
            except Exception as exc:
                return f"{kind} plugin {key!r} not available yet: {exc}"
    return None


def test_example_file_loads_with_the_shipped_plugins():
    reason = _shipped_plugins_problem()
    if reason:
        pytest.skip(reason)
    cfg = load_config(EXAMPLE)
    assert cfg == default_config()
    assert type(cfg.camera.options) is registry.load("cameras", "synthetic").Options


def _real_camera(key: str) -> None:
    try:
        registry.load("cameras", key)
    except Exception as exc:
        pytest.skip(f"camera plugin {key!r} not available: {exc}")


def test_camera_files_and_carrier_types_are_checked(tmp_path):
    # What would leave `run` in CAMERA_FAULT for good is a configuration problem, named by key and line.
    for key in ("dataset", "realsense-playback", "synthetic"):
        _real_camera(key)
    path = write(tmp_path, "camera:\n  plugin: dataset\n  options:\n    path: nowhere\n")
    assert only_problem(path) == (f"{path}:4: camera.options.path: {tmp_path / 'nowhere'}: "
                                  f"dataset folder does not exist")
    path = write(tmp_path, "camera:\n  plugin: realsense-playback\n  options: {path: r.db3}\n")
    assert only_problem(path) == f"{path}:3: camera.options.path: {tmp_path / 'r.db3'}: recording not found"
    path = write(tmp_path, "camera:\n  plugin: synthetic\n  options:\n    carrier_types:\n      - euro_pallet\n"
                           "      - crate\n")
    assert only_problem(path).startswith(f"{path}:6: camera.options.carrier_types[1]: ['crate'] are not in the "
                                         f"catalogue {DEFAULT_CATALOGUE_DIR} (known: euro_pallet, ")
    path = write(tmp_path, "camera:\n  plugin: synthetic\n  options: {catalogue_dir: none}\n")
    assert only_problem(path) == (f"{path}:3: camera.options.catalogue_dir: carrier catalogue: "
                                  f"{tmp_path / 'none'}: carrier catalogue folder does not exist")
    (tmp_path / "set").mkdir()
    (tmp_path / "r.db3").write_bytes(b"")
    cfg = load_config(write(tmp_path, "camera: {plugin: dataset, options: {path: set}}\n"))
    assert cfg.camera.options.path == tmp_path / "set"
    assert load_config(write(tmp_path, "camera: {plugin: realsense-playback, options: {path: r.db3}}\n"))


def test_realsense_stream_size_is_checked(tmp_path):
    _real_camera("realsense")
    path = write(tmp_path, "camera:\n  plugin: realsense\n  options:\n    width_px: 1000\n    height_px: 333\n")
    assert only_problem(path) == (f"{path}:3: camera.options: 1000x333: the D455 streams depth and colour at "
                                  f"424x240, 480x270, 640x360, 640x480, 848x480, 1280x720")


def test_realsense_reconnect_options_of_0_2_say_they_were_removed(tmp_path):
    # The frame hub owns reconnecting now; a 0.2 configuration must say so, not just "extra input".
    _real_camera("realsense")
    path = write(tmp_path, "camera:\n  plugin: realsense\n  options:\n    reconnect_max_ms: 5000\n")
    assert only_problem(path) == (f"{path}:3: camera.options: reconnect_max_ms: removed in 0.3: the service's frame "
                                  "hub reopens a lost camera with its own backoff; remove it")


def test_validate_config_output_into_a_closed_pipe_is_quiet():
    # `validate-config FILE | head -3`: the reader is gone before the output is written.
    import os
    import subprocess
    import sys

    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        proc = subprocess.run([sys.executable, "-m", "appliance.cli", "validate-config"], cwd=REPO, stdout=write_end,
                              stderr=subprocess.PIPE, text=True, timeout=60)
    finally:
        os.close(write_end)
    assert proc.returncode == 141 and proc.stderr == ""


def test_configuration_doc_is_generated_from_the_models():
    from appliance.config_docs import DOC_PATH, render_markdown

    assert DOC_PATH.read_text(encoding="utf-8") == render_markdown(), (
        "docs/configuration.md is out of date: run `.venv/bin/python -m appliance.config_docs --write`")


# --- validate-config -----------------------------------------------------------------------------

def run_cli(capsys, *argv: str) -> tuple[int, str]:
    code = cli_main(["validate-config", *argv])
    return code, capsys.readouterr().out


def test_validate_config_accepts_a_good_file(plugins, tmp_path, capsys):
    model = tmp_path / "m.onnx"
    model.write_bytes(b"onnx")
    path = write(tmp_path, f"detector: {{model_path: {model.name}}}\n")
    code, out = run_cli(capsys, str(path))
    assert code == 0, out
    assert out.startswith(f"{path}: valid") and "4 carrier types" in out and "euro_pallet" in out


def test_validate_config_prints_every_problem_and_exits_1(plugins, tmp_path, capsys):
    path = write(tmp_path, "camera:\n  options: {fps: 0}\nenvelope: {yaw: 3}\n")
    code, out = run_cli(capsys, str(path))
    assert code == 1
    lines = out.splitlines()
    assert lines[0].startswith(f"{path}:2: camera.options.fps: ")
    assert lines[1] == f"{path}:3: envelope.yaw: unknown key (not allowed here)"
    assert lines[2] == f"{path}: 2 problems"


def test_validate_config_checks_catalogue_and_model(plugins, tmp_path, capsys):
    bad_types = tmp_path / "types"
    bad_types.mkdir()
    (bad_types / "crate.yaml").write_text("code: 9\nname: crate\nface: {width_mm: 0, height_mm: 100}\n")
    path = write(tmp_path, "catalogue_dir: types\ndetector:\n  model_path: nowhere.onnx\n")
    code, out = run_cli(capsys, str(path))
    assert code == 1
    assert f"{bad_types / 'crate.yaml'}:3: face.width_mm: " in out
    assert f"{path}:3: detector.model_path: landmark model {tmp_path / 'nowhere.onnx'} does not exist" in out
    code, out = run_cli(capsys, str(path), "--catalogue", str(tmp_path / "absent"))
    assert code == 1 and f"--catalogue: {tmp_path / 'absent'}: carrier catalogue folder does not exist" in out


def test_print_defaults_is_a_complete_valid_file(plugins, tmp_path, capsys):
    code, out = run_cli(capsys, "--print-defaults")
    assert code == 0
    assert load_config(write(tmp_path, out)) == default_config()
    assert "mounting:" in out and "fps: 30" in out


def test_schema_comes_from_the_same_models(plugins, capsys):
    code, out = run_cli(capsys, "--schema")
    assert code == 0
    schema = json.loads(out)
    assert schema["additionalProperties"] is False
    camera = schema["$defs"]["CameraSettings"]
    assert camera["properties"]["plugin"]["enum"] == sorted(registry.IN_TREE["cameras"])
    then = [c["then"]["properties"]["options"]["$ref"] for c in camera["allOf"]]
    assert then and all(ref.startswith("#/$defs/") for ref in then)
    fps = schema["$defs"][then[0].rsplit("/", 1)[-1]]["properties"]["fps"]
    assert fps["description"] == "Frames per second." and fps["maximum"] == 90
    mounting = schema["$defs"]["MountingSettings"]["properties"]["pitch_deg"]
    assert mounting["default"] == 10.0 and "looks down" in mounting["description"]
