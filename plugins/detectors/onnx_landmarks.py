"""``onnx`` detector: the two-branch landmark network run with onnxruntime (never torch).

Passes, at most ``max_passes`` in all:
1. the envelope crop of the expected pose (the whole placement envelope plus margin);
2. when a corner comes out near the crop border or with low confidence (the carrier lies at
   or beyond the envelope's edge), the same window again, centred on that prediction;
3. ``refine_passes`` tight refinement crops around the prediction, which see the face at a higher resolution.
The model's json sidecar supplies the input spec, so preprocessing is exactly that of training.

``Landmarks.confidence`` is, per corner, the share of the heatmap's probability within about
3 crop pixels of the reported point (0..1); low values go with large errors (occluded or
unseen corners). The study's regression variant has no confidence and reports 1.0.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from appliance.catalogue import CarrierType
from appliance.detector import LandmarkDetector
from appliance.domain import Landmarks, Pose, RGBDFrame
from appliance.errors import ModelError, OperationError
from appliance.geometry import RigidTransform
from appliance.landmarks import preprocessing as pp
from appliance.landmarks.model_files import OUTPUT_NAMES, ModelInfo, check_session_io, read_model_info

log = logging.getLogger(__name__)

DEFAULT_MODEL = Path(__file__).resolve().parents[2] / "appliance" / "data" / "models" / "landmarks.onnx"


class Options(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    model_path: Path = Field(DEFAULT_MODEL, description="Landmark model (ONNX) with its json sidecar next to it; "
                             "default: the shipped appliance/data/models/landmarks.onnx.")
    max_passes: int = Field(3, ge=1, le=6, description="Most network passes per frame (first, re-centred, refinement).")
    refine_passes: int = Field(1, ge=0, le=4, description="Tight refinement passes around the prediction at the end "
                               "(within max_passes).")
    recrop_confidence: float = Field(0.25, ge=0, le=1, description="A pass whose lowest landmark confidence is "
                                     "below this is re-run centred on its prediction.")
    border_fraction: float = Field(0.04, ge=0, le=0.4, description="A pass with a corner within this fraction of "
                                   "the crop size of its border is re-run centred on its prediction.")
    use_hints: bool = Field(True, description="Look first where the corners were a moment ago: in the frame on hand "
                            "while the one to answer from is awaited, or in the last valid continuous update. One "
                            "network pass instead of two on the answering frame; off: every frame gets the full search.")
    hint_confidence: float = Field(0.5, ge=0, le=1, description="A pass around where the corners were a moment "
                                   "ago (continuous updates, or the frame on hand when a request arrives) is kept "
                                   "when every corner has at least this confidence and none is near its crop's "
                                   "border; otherwise the detector searches the whole envelope as usual.")
    intra_op_threads: int = Field(1, ge=1, le=64, description="onnxruntime threads within an operator. 1 on a 2-core "
                                  "PC: the network's operators are too small to gain from a second thread (4.6-4.9 ms "
                                  "a frame alone either way), and the second core stays free for camera, PLC and pose.")
    spin_wait: bool = Field(False, description="onnxruntime worker threads spin briefly for work instead of "
                            "sleeping: a faster detector alone, but in the service the spinning takes the CPU "
                            "that pose estimation, camera and PLC need (bench: pipeline p50 15.4 ms with, 10.7 "
                            "without).")
    warmup_runs: int = Field(5, ge=0, le=100, description="Inference runs on a blank input at load().")
    check_hash: bool = Field(True, description="Refuse a model whose sha256 differs from its sidecar's.")


class OnnxLandmarkDetector(LandmarkDetector):
    key: ClassVar[str] = "onnx"
    Options: ClassVar[type[BaseModel]] = Options

    def __init__(self, options: Options | dict | None = None) -> None:
        if options is None:
            options = Options()
        elif isinstance(options, dict):
            options = Options.model_validate(options)
        super().__init__(options)
        self.options: Options = options
        self.uses_hint = options.use_hints
        self._session = None
        self.info: ModelInfo | None = None
        self.last_passes = 0

    @classmethod
    def check_model_files(cls, options: Options) -> None:
        """The sidecar beside the model, and the model's sha256 against it (unless ``check_hash`` is off)."""
        read_model_info(options.model_path, check_hash=options.check_hash)

    def load(self) -> None:
        import onnxruntime as ort

        o = self.options
        info = read_model_info(o.model_path, check_hash=o.check_hash)
        so = ort.SessionOptions()
        so.intra_op_num_threads = o.intra_op_threads
        so.inter_op_num_threads = 1
        so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        # spinning workers answer the many small operators of this network without a wake-up each
        # time (1.9 -> 1.2 ms a pass on 2 cores alone), but in the service they starve the other stages
        so.add_session_config_entry("session.intra_op.allow_spinning", "1" if o.spin_wait else "0")
        try:
            session = ort.InferenceSession(str(o.model_path), so, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own exception types for a bad graph
            raise ModelError(f"landmark model {o.model_path}: onnxruntime cannot load it: {exc}") from exc
        check_session_io(session, info)
        self._session, self.info = session, info
        spec = info.spec
        blank = {"colour": np.zeros((1, 3, spec.height, spec.width), np.float32),
                 "depth": np.zeros((1, 2, spec.height, spec.width), np.float32),
                 "geometry": np.full((1, 2), 0.5, np.float32)}
        t0 = time.perf_counter()
        for _ in range(o.warmup_runs):
            session.run(list(OUTPUT_NAMES), blank)
        log.info("landmark model %s loaded (%s head, %dx%d input, sha256 %s), warm-up %.1f ms",
                 o.model_path.name, info.network.get("head"), spec.width, spec.height, info.sha256[:12],
                 (time.perf_counter() - t0) * 1000.0)

    def unload(self) -> None:
        """Release the onnxruntime session (blocking part of close(); safe twice)."""
        self._session = None

    async def close(self) -> None:
        self.unload()

    def model_sha256(self) -> str | None:
        if self.info is None:  # not loaded yet
            return None
        return self.info.sha256 or None

    def _run(self, inp: pp.NetInput) -> tuple[np.ndarray, np.ndarray]:
        feed = {"colour": inp.colour[None], "depth": inp.depth[None], "geometry": inp.geometry[None]}
        try:
            points, confidence = self._session.run(list(OUTPUT_NAMES), feed)
        except Exception as exc:
            raise OperationError(f"landmark inference failed: {exc}") from exc
        return points[0].astype(np.float64), confidence[0].astype(np.float64)

    def detect(self, frame: RGBDFrame, carrier: CarrierType, expected: Pose,
               vehicle_from_camera: RigidTransform, hint: np.ndarray | None = None) -> Landmarks:
        c2v, ref = self._request_geometry(carrier, expected, vehicle_from_camera)
        o, spec = self.options, self.info.spec
        color, depth, scale = frame.color, frame.depth, frame.depth_scale_mm
        hint_passes = 0
        if hint is not None:
            # Where the corners were moments ago: one refinement-style pass there replaces the
            # envelope search and the refinement, when it finds them confidently inside its crop.
            hint = np.asarray(hint, dtype=np.float64)
            if hint.shape == (4, 2) and np.all(np.isfinite(hint)):
                crop = pp.refine_crop(hint, spec)
                pts, conf = self._run(pp.prepare_arrays(color, depth, carrier, ref, crop, hint, spec, scale))
                if conf.min() >= o.hint_confidence and not pp.near_border(pts, crop, o.border_fraction):
                    return self._landmarks(crop.to_image(pts), conf, 1)
                hint_passes = 1  # not there (any more): the search below has its usual pass budget
        uv, conf, passes = self._search(frame, carrier, expected, c2v, ref, o.refine_passes)
        return self._landmarks(uv, conf, passes + hint_passes)

    def locate(self, frame: RGBDFrame, carrier: CarrierType, expected: Pose,
               vehicle_from_camera: RigidTransform) -> np.ndarray | None:
        """The search without its refinement pass: where to put the refinement crop in a later
        frame (``detect(hint=...)``); None when the corners were not confidently found."""
        c2v, ref = self._request_geometry(carrier, expected, vehicle_from_camera)
        uv, conf, _ = self._search(frame, carrier, expected, c2v, ref, 0)
        if not np.all(np.isfinite(uv)) or not conf.min() >= self.options.recrop_confidence:
            return None
        return uv

    def _request_geometry(self, carrier: CarrierType, expected: Pose,
                          vehicle_from_camera: RigidTransform) -> tuple[RigidTransform, float]:
        """camera_from_vehicle and the reference depth of the request (the zero of the normalised depth)."""
        if self._session is None or self.info is None:
            raise OperationError("landmark detector used before load()")
        c2v = vehicle_from_camera.inverse()
        return c2v, pp.reference_depth_mm(carrier, expected, c2v)

    def _search(self, frame: RGBDFrame, carrier: CarrierType, expected: Pose, c2v: RigidTransform, ref: float,
                refine_passes: int) -> tuple[np.ndarray, np.ndarray, int]:
        """Envelope crop, re-centred crops when misplaced beyond it, then ``refine_passes`` tight ones."""
        o, spec = self.options, self.info.spec
        color, depth, scale, intr = frame.color, frame.depth, frame.depth_scale_mm, frame.intrinsics
        prior = pp.project_clamped(intr, pp.face_corners_camera(carrier, expected, c2v))
        crop = pp.Crop.around(pp.envelope_box(carrier, expected, c2v, intr, spec), spec.width, spec.height)
        inp = pp.prepare_arrays(color, depth, carrier, ref, crop, prior, spec, scale)
        pts, conf = self._run(inp)
        uv = crop.to_image(pts)
        passes = 1
        # misplaced beyond what the window covers: look again where the corners seem to be
        reserve = min(refine_passes, o.max_passes - 1)
        while passes < o.max_passes - reserve and (
                conf.min() < o.recrop_confidence or pp.near_border(pts, crop, o.border_fraction)):
            crop = pp.recentred_crop(crop, uv)
            inp = pp.prepare_arrays(color, depth, carrier, ref, crop, prior, spec, scale)
            pts, conf = self._run(inp)
            uv = crop.to_image(pts)
            passes += 1
        for _ in range(min(refine_passes, o.max_passes - passes)):
            crop = pp.refine_crop(uv, spec)
            inp = pp.prepare_arrays(color, depth, carrier, ref, crop, uv, spec, scale)
            pts, conf = self._run(inp)
            uv = crop.to_image(pts)
            passes += 1
        return uv, conf, passes

    def _landmarks(self, uv: np.ndarray, conf: np.ndarray, passes: int) -> Landmarks:
        self.last_passes = passes
        if not np.all(np.isfinite(uv)):
            raise OperationError(f"landmark model {self.options.model_path.name} returned non-finite coordinates")
        return Landmarks(uv.astype(np.float64), np.clip(np.nan_to_num(conf, nan=0.0), 0.0, 1.0))
