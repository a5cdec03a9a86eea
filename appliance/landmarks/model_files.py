"""Landmark model files: the ONNX graph and its json sidecar (hash, input spec, provenance).

``landmarks.onnx`` comes with ``landmarks.json``: the sha256 of the ONNX file, the
``InputSpec`` the network was trained with (so inference preprocesses exactly as training
did), the network configuration and how it was trained. The loader refuses a model whose
hash or input shapes do not match, naming the file and what is wrong.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from appliance.errors import ModelError
from appliance.landmarks.preprocessing import InputSpec

SIDECAR_FORMAT = 1
INPUT_NAMES = ("colour", "depth", "geometry")
OUTPUT_NAMES = ("points", "confidence")


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def sidecar_path(model_path: Path) -> Path:
    return Path(model_path).with_suffix(".json")


def expected_input_shapes(spec: InputSpec) -> dict[str, tuple[int, ...]]:
    """Per input, the shape without the batch axis."""
    return {"colour": (3, spec.height, spec.width), "depth": (2, spec.height, spec.width), "geometry": (2,)}


@dataclass(slots=True)
class ModelInfo:
    """What the sidecar says about a model."""

    path: Path
    sha256: str
    spec: InputSpec
    network: dict[str, Any]
    training: dict[str, Any] = field(default_factory=dict)
    metrics: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {"format": SIDECAR_FORMAT, "model": self.path.name, "sha256": self.sha256,
                "inputs": {k: ["batch", *v] for k, v in expected_input_shapes(self.spec).items()},
                "outputs": {"points": ["batch", 4, 2], "confidence": ["batch", 4]},
                "input_spec": self.spec.to_dict(), "network": self.network,
                "training": self.training, "metrics": self.metrics}

    def write(self) -> Path:
        out = sidecar_path(self.path)
        tmp = out.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(self.to_json(), indent=1, sort_keys=False) + "\n", encoding="utf-8")
        tmp.replace(out)
        return out


def write_sidecar(model_path: Path, spec: InputSpec, network: dict[str, Any], training: dict[str, Any],
                  metrics: dict[str, Any] | None = None) -> ModelInfo:
    info = ModelInfo(Path(model_path), sha256_file(Path(model_path)), spec, network, training, metrics or {})
    info.write()
    return info


def read_model_info(model_path: Path | str, check_hash: bool = True) -> ModelInfo:
    """Read and check the sidecar of ``model_path``; ModelError names what is wrong."""
    model_path = Path(model_path)
    if not model_path.is_file():
        raise ModelError(f"landmark model {model_path}: file does not exist")
    side = sidecar_path(model_path)
    if not side.is_file():
        raise ModelError(f"landmark model {model_path}: its sidecar {side.name} (sha256 and input spec) is missing")
    try:
        doc = json.loads(side.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelError(f"landmark model sidecar {side}: unreadable JSON: {exc}") from exc
    if not isinstance(doc, dict) or doc.get("format") != SIDECAR_FORMAT:
        raise ModelError(f"landmark model sidecar {side}: not a format-{SIDECAR_FORMAT} sidecar")
    try:
        spec = InputSpec.from_dict(doc["input_spec"])
        sha = str(doc["sha256"])
        network = dict(doc["network"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelError(f"landmark model sidecar {side}: needs sha256, input_spec and network ({exc})") from exc
    if check_hash:
        actual = sha256_file(model_path)
        if actual != sha:
            raise ModelError(
                f"landmark model {model_path}: sha256 is {actual} but {side.name} says {sha}; the file was "
                f"altered or does not belong to this sidecar (retrain or restore both files, docs/training.md)")
    return ModelInfo(model_path, sha, spec, network, dict(doc.get("training", {})), dict(doc.get("metrics", {})))


def check_session_io(session: Any, info: ModelInfo) -> None:
    """The onnxruntime session's inputs and outputs must be those the sidecar's spec promises."""
    want = expected_input_shapes(info.spec)
    got = {i.name: tuple(i.shape[1:]) for i in session.get_inputs()}
    if set(got) != set(want):
        raise ModelError(f"landmark model {info.path}: inputs are {sorted(got)}, expected {sorted(want)}")
    for name, shape in want.items():
        if tuple(got[name]) != shape:
            raise ModelError(f"landmark model {info.path}: input {name!r} has shape (batch, "
                             f"{', '.join(map(str, got[name]))}) but the input spec needs (batch, "
                             f"{', '.join(map(str, shape))})")
    outs = [o.name for o in session.get_outputs()]
    if outs[:2] != list(OUTPUT_NAMES):
        raise ModelError(f"landmark model {info.path}: outputs are {outs}, expected {list(OUTPUT_NAMES)}")
