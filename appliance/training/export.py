"""ONNX export and the torch-vs-onnxruntime equivalence check."""

from __future__ import annotations

import logging
import warnings
from pathlib import Path

import numpy as np
import torch

from appliance.errors import ModelError
from appliance.landmarks.model_files import INPUT_NAMES, OUTPUT_NAMES
from appliance.training.network import LandmarkNet

log = logging.getLogger(__name__)

OPSET = 17
POINT_TOLERANCE_PX = 1e-3
CONFIDENCE_TOLERANCE = 1e-4


def export_onnx(model: LandmarkNet, path: Path) -> Path:
    """Write ``model`` (eval mode, float32, dynamic batch) as one self-contained ONNX file."""
    model = model.eval()
    cfg = model.config
    h, w = cfg["height"], cfg["width"]
    args = (torch.zeros(1, 3, h, w), torch.zeros(1, 2, h, w), torch.full((1, 2), 0.5))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".onnx.tmp")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation notice
        torch.onnx.export(model, args, str(tmp), input_names=list(INPUT_NAMES), output_names=list(OUTPUT_NAMES),
                          dynamic_axes={n: {0: "batch"} for n in (*INPUT_NAMES, *OUTPUT_NAMES)},
                          opset_version=OPSET, dynamo=False, do_constant_folding=True)
    import onnx  # training extra

    onnx.checker.check_model(str(tmp))
    tmp.replace(path)
    return path


def check_equivalence(model: LandmarkNet, path: Path, colour: np.ndarray, depth: np.ndarray,
                      geometry: np.ndarray) -> dict[str, float]:
    """Run the same inputs through torch and onnxruntime; ModelError when they differ.

    Returns the largest differences (points in crop pixels, confidence)."""
    import onnxruntime as ort

    model = model.eval()
    with torch.no_grad():
        tp, tc = model(torch.from_numpy(colour), torch.from_numpy(depth), torch.from_numpy(geometry))
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    op, oc = sess.run(list(OUTPUT_NAMES), {"colour": colour, "depth": depth, "geometry": geometry})
    # batch 1 too: the runtime runs one frame at a time
    op1, oc1 = sess.run(list(OUTPUT_NAMES), {"colour": colour[:1], "depth": depth[:1], "geometry": geometry[:1]})
    dp = float(max(np.abs(op - tp.numpy()).max(), np.abs(op1 - tp.numpy()[:1]).max()))
    dc = float(max(np.abs(oc - tc.numpy()).max(), np.abs(oc1 - tc.numpy()[:1]).max()))
    log.info("torch vs onnxruntime on %d crops: max |points| diff %.2e px, max |confidence| diff %.2e",
             len(colour), dp, dc)
    if not (dp <= POINT_TOLERANCE_PX and dc <= CONFIDENCE_TOLERANCE):
        raise ModelError(f"{path}: onnxruntime disagrees with torch: max point difference {dp:.3g} px "
                         f"(allowed {POINT_TOLERANCE_PX}), confidence {dc:.3g} (allowed {CONFIDENCE_TOLERANCE})")
    return {"max_point_diff_px": dp, "max_confidence_diff": dc, "crops": int(len(colour))}
