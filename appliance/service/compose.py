"""Composition: the plugins one service runs, resolved from the configuration before the service is built.

A part handed in (a test's stand-in, the demo's oracle pipeline, bench's in-process camera) is used
as it is; every other part is built here from its configured plugin. This is the one place where
configuration becomes plugins.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from appliance import registry
from appliance.camera import CameraSource
from appliance.camera_process import build_camera
from appliance.catalogue import Catalogue, load_catalogue
from appliance.config import AppConfig
from appliance.plc.link import PlcLink

if TYPE_CHECKING:
    from appliance.pipeline import PerceptionPipeline, Pipeline


@dataclass(frozen=True, slots=True)
class Parts:
    """The plugins of one service."""

    catalogue: Catalogue
    camera: CameraSource
    link: PlcLink
    pipeline: PerceptionPipeline
    #: True when the pipeline was built from the configuration, so a model reload may build it again;
    #: a pipeline that was handed in (demo, tests) is kept as it is.
    pipeline_from_config: bool


def build_pipeline(config: AppConfig, catalogue: Catalogue) -> Pipeline:
    """The configured pipeline (detector plugin, pose, validity); its model loads when the service starts."""
    from appliance.pipeline import Pipeline  # pose and validity load with the first pipeline, not with this module

    detector = registry.load("detectors", config.detector.plugin)(config.detector.options)
    return Pipeline(catalogue, detector, config.pose, config.validity, config.envelope)


def compose(config: AppConfig, *, catalogue: Catalogue | None = None, camera: CameraSource | None = None,
            link: PlcLink | None = None, pipeline: PerceptionPipeline | None = None) -> Parts:
    """The parts given, and the configured plugin for each part not given."""
    catalogue = catalogue if catalogue is not None else load_catalogue(config.catalogue_dir)
    camera = camera if camera is not None else build_camera(config.camera.plugin, config.camera.options)
    link = link if link is not None else registry.load("plc", config.plc.plugin)(config.plc.options)
    from_config = pipeline is None
    pipeline = pipeline if pipeline is not None else build_pipeline(config, catalogue)
    return Parts(catalogue, camera, link, pipeline, pipeline_from_config=from_config)
