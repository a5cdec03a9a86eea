"""Reader and writer of the RGB-D dataset layout (BOP plus the carrier extension).

Layout and conventions: shared/spec/dataset-format.md. The synthetic generator
writes through ``DatasetWriter``; training, ``eval`` and the dataset camera read
through ``DatasetReader``, so a dataset made by anyone else in this layout works
unchanged.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from appliance.catalogue import Catalogue, CarrierType
from appliance.domain import Pose, RGBDFrame
from appliance.errors import DatasetError
from appliance.geometry import CameraIntrinsics, RigidTransform, pose_from_model_to_camera

ROTATION_TOLERANCE = 1e-3  # BOP files round their matrices; anything farther off is not a rotation


class CarrierInView:
    """Behaviour shared by the carriers of a dataset frame and of a recorded frame (``model_to_camera``)."""

    __slots__ = ()
    model_to_camera: RigidTransform

    def pose(self, vehicle_from_camera: RigidTransform) -> Pose:
        return pose_from_model_to_camera(self.model_to_camera, vehicle_from_camera.inverse())


class RequestedTarget:
    """Behaviour shared by a dataset sample and a recorded frame's ground truth: the carrier that
    answers the frame's request, and its true pose (``carriers``, ``request``, ``vehicle_from_camera``)."""

    __slots__ = ()
    carriers: Sequence[CarrierInView]
    request: FrameRequest | None
    vehicle_from_camera: RigidTransform

    @property
    def target(self) -> Any:  # the carrier class of the subclass (GroundTruthCarrier, RecordedCarrier), or None
        if self.request is None or self.request.target is None:
            return None
        return self.carriers[self.request.target]

    def true_pose(self) -> Pose | None:
        t = self.target
        return None if t is None else t.pose(self.vehicle_from_camera)


@dataclass(frozen=True, slots=True)
class GroundTruthCarrier(CarrierInView):
    """One carrier in view: its type and BOP model-to-camera transform."""

    carrier_type: CarrierType
    model_to_camera: RigidTransform
    obj_id: int
    visible_fraction: float | None = None  # from scene_gt_info.json when present


@dataclass(frozen=True, slots=True)
class FrameRequest:
    """scene_request.json entry: what the PLC asked and which carrier answers it."""

    carrier_type: str
    expected: Pose
    target: int | None  # index into the frame's ground truth, None: no such carrier in view


@dataclass(frozen=True, slots=True)
class SampleRef:
    split: str
    scene_id: int
    im_id: int


@dataclass(slots=True)
class Sample(RequestedTarget):
    ref: SampleRef
    frame: RGBDFrame
    vehicle_from_camera: RigidTransform
    carriers: list[GroundTruthCarrier]
    request: FrameRequest | None
    extra: dict[str, Any] = field(default_factory=dict)  # unknown per-image keys, kept


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise DatasetError(f"{path}: missing") from exc
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{path}: unreadable JSON: {exc}") from exc


def _floats(value: Any, n: int, where: str) -> list[float]:
    if not isinstance(value, list) or len(value) != n:
        raise DatasetError(f"{where}: expected a list of {n} numbers")
    try:
        out = [float(v) for v in value]
    except (TypeError, ValueError) as exc:
        raise DatasetError(f"{where}: expected a list of {n} numbers") from exc
    if not all(math.isfinite(v) for v in out):
        raise DatasetError(f"{where}: contains NaN or infinity")
    return out


def _rotation(value: Any, where: str) -> list[float]:
    """A row-major 3x3 rotation: orthonormal (to rounding in the file) and right-handed."""
    R9 = _floats(value, 9, where)
    R = np.asarray(R9).reshape(3, 3)
    if not (np.allclose(R @ R.T, np.eye(3), atol=ROTATION_TOLERANCE)
            and abs(np.linalg.det(R) - 1.0) <= ROTATION_TOLERANCE):
        raise DatasetError(f"{where}: [{', '.join(f'{v:.4g}' for v in R9)}] is not a rotation matrix "
                           "(orthonormal with determinant +1)")
    return R9


def _intrinsics(value: Any, width: int, height: int, where: str) -> CameraIntrinsics:
    K = _floats(value, 9, where)
    if not (K[0] > 0 and K[4] > 0):
        raise DatasetError(f"{where}: focal lengths fx {K[0]:g} and fy {K[4]:g} must be positive")
    return CameraIntrinsics.from_cam_K(K, width, height)


def _number(value: Any, where: str) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError) as exc:
        raise DatasetError(f"{where}: {value!r} is not a number") from exc
    if not math.isfinite(out):
        raise DatasetError(f"{where}: {value!r} is not a finite number")
    return out


def _read_image(path: Path, flags: int) -> np.ndarray:
    """The decoded image; read by Python, so that a missing file is this error alone (cv2.imread
    would also print its own warning to stderr)."""
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as exc:
        raise DatasetError(f"{path}: missing or not a readable image ({exc.strerror or exc})") from exc
    image = cv2.imdecode(data, flags) if data.size else None
    if image is None:
        raise DatasetError(f"{path}: missing or not a readable image")
    return image


def _im_ids(keys: set[str]) -> str:
    """``keys`` as a short list for a message ("" when empty)."""
    keys = sorted(keys, key=lambda k: (len(k), k))
    return ", ".join(keys[:5]) + (f" and {len(keys) - 5} more" if len(keys) > 5 else "")


class DatasetReader:
    """Reads a dataset folder; every problem is a DatasetError naming the file and key."""

    def __init__(self, root: Path | str, catalogue: Catalogue) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise DatasetError(f"{self.root}: dataset folder does not exist")
        self.catalogue = catalogue
        self.obj_types: dict[int, CarrierType] = {}
        carriers_path = self.root / "carriers.json"
        raw = _read_json(carriers_path)
        if not isinstance(raw, dict):
            raise DatasetError(f"{carriers_path}: expected an object of obj_id -> {{name}}")
        for key, value in raw.items():
            try:
                obj_id = int(key)
            except ValueError as exc:
                raise DatasetError(f"{carriers_path}: key {key!r} is not an integer obj_id") from exc
            name = value.get("name") if isinstance(value, dict) else None
            if not isinstance(name, str):
                raise DatasetError(f"{carriers_path}: {key}: needs {{\"name\": <carrier type>}}")
            ct = catalogue.by_name(name)
            if ct is None:
                raise DatasetError(f"{carriers_path}: {key}: carrier type {name!r} is not in the catalogue "
                                   f"(known: {', '.join(catalogue.names())})")
            self.obj_types[obj_id] = ct
        self._scene_cache: dict[tuple[str, int], dict[str, Any]] = {}

    def splits(self) -> list[str]:
        return sorted(p.name for p in self.root.iterdir() if p.is_dir() and any(p.glob("[0-9]" * 6)))

    def scenes(self, split: str) -> list[int]:
        d = self.root / split
        if not d.is_dir():
            raise DatasetError(f"{d}: no such split (splits: {', '.join(self.splits())})")
        return sorted(int(p.name) for p in d.iterdir() if p.is_dir() and p.name.isdigit())

    def refs(self, split: str | None = None) -> list[SampleRef]:
        """Every image of a split (or of all splits), in order."""
        out = []
        for sp in [split] if split else self.splits():
            for scene_id in self.scenes(sp):
                cams = self._scene(sp, scene_id)["camera"]
                out.extend(SampleRef(sp, scene_id, im) for im in sorted(int(k) for k in cams))
        return out

    def __iter__(self) -> Iterator[Sample]:
        for ref in self.refs():
            yield self.load(ref)

    def _scene(self, split: str, scene_id: int) -> dict[str, Any]:
        key = (split, scene_id)
        if key not in self._scene_cache:
            d = self.root / split / f"{scene_id:06d}"
            scene = {"dir": d, "camera": _read_json(d / "scene_camera.json"), "gt": _read_json(d / "scene_gt.json")}
            req_path = d / "scene_request.json"
            scene["request"] = _read_json(req_path) if req_path.exists() else {}
            info_path = d / "scene_gt_info.json"
            scene["gt_info"] = _read_json(info_path) if info_path.exists() else {}
            for name in ("camera", "gt", "request", "gt_info"):
                if not isinstance(scene[name], dict):
                    raise DatasetError(f"{d}: {name} file must hold an object keyed by im_id")
            # scene_camera.json lists the images: one that only the other files name would be left out unseen
            for name, file in (("gt", "scene_gt.json"), ("request", "scene_request.json")):
                if missing := _im_ids(scene[name].keys() - scene["camera"].keys()):
                    raise DatasetError(f"{d / 'scene_camera.json'}: no entry for image {missing} (listed in {file})")
            if missing := _im_ids(scene["camera"].keys() - scene["gt"].keys()):
                raise DatasetError(f"{d / 'scene_gt.json'}: no entry for image {missing} ([] when no carrier is in view)")
            if len(self._scene_cache) > 64:
                self._scene_cache.clear()
            self._scene_cache[key] = scene
        return self._scene_cache[key]

    def load(self, ref: SampleRef) -> Sample:
        scene = self._scene(ref.split, ref.scene_id)
        d: Path = scene["dir"]
        k = str(ref.im_id)
        cam = scene["camera"].get(k)
        where = f"{d / 'scene_camera.json'}: {k}"
        if not isinstance(cam, dict):
            raise DatasetError(f"{where}: no entry for this image")
        try:
            width, height = int(cam["width"]), int(cam["height"])
        except (KeyError, TypeError, ValueError) as exc:
            raise DatasetError(f"{where}: needs integer width and height") from exc
        if width < 1 or height < 1:
            raise DatasetError(f"{where}: width and height must be positive, got {width}x{height}")
        intr = _intrinsics(cam.get("cam_K"), width, height, f"{where}.cam_K")
        depth_scale = _number(cam.get("depth_scale", 1.0), f"{where}.depth_scale")
        if not depth_scale > 0:
            raise DatasetError(f"{where}.depth_scale: must be a positive number")
        w2c = RigidTransform.from_bop(_rotation(cam.get("cam_R_w2c"), f"{where}.cam_R_w2c"),
                                      _floats(cam.get("cam_t_w2c"), 3, f"{where}.cam_t_w2c"))
        color, depth = self._images(d, ref.im_id, width, height)
        frame = RGBDFrame(color, depth, intr, depth_scale, 0.0, ref.im_id, w2c.inverse())

        carriers = []
        infos = scene["gt_info"].get(k, [])
        if not isinstance(infos, list):
            raise DatasetError(f"{d / 'scene_gt_info.json'}: {k}: expected a list, one entry per carrier of scene_gt.json")
        gts = scene["gt"][k]
        if not isinstance(gts, list):
            raise DatasetError(f"{d / 'scene_gt.json'}: {k}: expected a list of carriers ([] for none)")
        for i, g in enumerate(gts):
            gw = f"{d / 'scene_gt.json'}: {k}[{i}]"
            obj_id = g.get("obj_id") if isinstance(g, dict) else None
            if not isinstance(obj_id, int) or isinstance(obj_id, bool):
                raise DatasetError(f"{gw}: needs an integer obj_id, cam_R_m2c, cam_t_m2c")
            ct = self.obj_types.get(obj_id)
            if ct is None:
                raise DatasetError(f"{gw}: obj_id {obj_id} is not listed in carriers.json")
            m2c = RigidTransform.from_bop(_rotation(g.get("cam_R_m2c"), f"{gw}.cam_R_m2c"),
                                          _floats(g.get("cam_t_m2c"), 3, f"{gw}.cam_t_m2c"))
            vis = infos[i].get("visib_fract") if i < len(infos) and isinstance(infos[i], dict) else None
            if vis is not None:
                vis = _number(vis, f"{d / 'scene_gt_info.json'}: {k}[{i}].visib_fract")
            carriers.append(GroundTruthCarrier(ct, m2c, obj_id, vis))

        request = None
        r = scene["request"].get(k)
        if r is not None:
            rw = f"{d / 'scene_request.json'}: {k}"
            try:
                exp = r["expected"]
                expected = Pose(*(_number(exp[key], f"{rw}.expected.{key}")
                                  for key in ("depth_mm", "offset_mm", "yaw_deg")))
                name = str(r["carrier_type"])
                target = r.get("target")
            except (KeyError, TypeError) as exc:
                raise DatasetError(f"{rw}: needs carrier_type, expected {{depth_mm, offset_mm, yaw_deg}}, target") from exc
            if not expected.depth_mm > 0:
                raise DatasetError(f"{rw}.expected.depth_mm: {expected.depth_mm:g} must be positive")
            if self.catalogue.by_name(name) is None:
                raise DatasetError(f"{rw}.carrier_type: {name!r} is not in the catalogue "
                                   f"(known: {', '.join(self.catalogue.names())})")
            if target is not None and not (isinstance(target, int) and not isinstance(target, bool)
                                           and 0 <= target < len(carriers)):
                raise DatasetError(f"{rw}.target: {target!r} is not an index into this image's {len(carriers)} carriers")
            request = FrameRequest(name, expected, target)
        known = {"cam_K", "depth_scale", "cam_R_w2c", "cam_t_w2c", "width", "height"}
        extra = {key: v for key, v in cam.items() if key not in known}
        return Sample(ref, frame, w2c.inverse(), carriers, request, extra)

    @staticmethod
    def _images(d: Path, im_id: int, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
        rgb_path = d / "rgb" / f"{im_id:06d}.png"
        depth_path = d / "depth" / f"{im_id:06d}.png"
        bgr = _read_image(rgb_path, cv2.IMREAD_COLOR)
        depth = _read_image(depth_path, cv2.IMREAD_UNCHANGED)
        if depth.dtype != np.uint16 or depth.ndim != 2:
            raise DatasetError(f"{depth_path}: depth must be a single-channel 16-bit PNG, got {depth.dtype} {depth.shape}")
        for path, img in ((rgb_path, bgr), (depth_path, depth)):
            if img.shape[:2] != (height, width):
                raise DatasetError(f"{path}: image is {img.shape[1]}x{img.shape[0]} but scene_camera.json says {width}x{height}")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), depth


class DatasetWriter:
    """Writes frames into the layout; scene JSON files are written when a scene is closed.

    Use as a context manager; obj_id of a carrier type is its catalogue code.
    """

    def __init__(self, root: Path | str, catalogue: Catalogue, png_compression: int = 1) -> None:
        self.root = Path(root)
        self.catalogue = catalogue
        self.png_params = [cv2.IMWRITE_PNG_COMPRESSION, int(png_compression)]
        self._used: dict[int, str] = {}
        self._open: dict[tuple[str, int], dict[str, dict[str, Any]]] = {}
        self.root.mkdir(parents=True, exist_ok=True)
        existing = self.root / "carriers.json"
        if existing.exists():
            for key, v in _read_json(existing).items():
                self._used[int(key)] = v["name"]

    def add(self, split: str, scene_id: int, im_id: int, frame: RGBDFrame, vehicle_from_camera: RigidTransform,
            carriers: list[tuple[CarrierType, RigidTransform, float | None]], request: FrameRequest | None,
            extra_camera: dict[str, Any] | None = None) -> None:
        """Add one image. ``carriers``: (type, model_to_camera, visible fraction or None)."""
        d = self.root / split / f"{scene_id:06d}"
        (d / "rgb").mkdir(parents=True, exist_ok=True)
        (d / "depth").mkdir(parents=True, exist_ok=True)
        name = f"{im_id:06d}.png"
        if not cv2.imwrite(str(d / "rgb" / name), cv2.cvtColor(frame.color, cv2.COLOR_RGB2BGR), self.png_params):
            raise DatasetError(f"{d / 'rgb' / name}: could not be written")
        if not cv2.imwrite(str(d / "depth" / name), frame.depth, self.png_params):
            raise DatasetError(f"{d / 'depth' / name}: could not be written")
        scene = self._open.setdefault((split, scene_id), {"camera": {}, "gt": {}, "request": {}, "gt_info": {}})
        w2c = vehicle_from_camera.inverse()
        R, t = w2c.to_bop()
        intr = frame.intrinsics
        scene["camera"][str(im_id)] = {"cam_K": intr.cam_K(), "depth_scale": frame.depth_scale_mm,
                                       "cam_R_w2c": R, "cam_t_w2c": t, "width": intr.width, "height": intr.height,
                                       **(extra_camera or {})}
        gts, infos = [], []
        for ct, m2c, vis in carriers:
            self._used[ct.code] = ct.name
            Rm, tm = m2c.to_bop()
            gts.append({"obj_id": ct.code, "cam_R_m2c": Rm, "cam_t_m2c": tm})
            infos.append({"visib_fract": None if vis is None else round(float(vis), 4)})
        scene["gt"][str(im_id)] = gts
        scene["gt_info"][str(im_id)] = infos
        if request is not None:
            scene["request"][str(im_id)] = {
                "carrier_type": request.carrier_type,
                "expected": {"depth_mm": request.expected.depth_mm, "offset_mm": request.expected.offset_mm,
                             "yaw_deg": request.expected.yaw_deg},
                "target": request.target,
            }

    def close_scene(self, split: str, scene_id: int) -> None:
        scene = self._open.pop((split, scene_id), None)
        if scene is None:
            return
        d = self.root / split / f"{scene_id:06d}"
        for name, key in (("scene_camera.json", "camera"), ("scene_gt.json", "gt"),
                          ("scene_request.json", "request"), ("scene_gt_info.json", "gt_info")):
            tmp = d / (name + ".tmp")
            tmp.write_text(json.dumps(scene[key], indent=1), encoding="utf-8")
            tmp.replace(d / name)
        self._write_carriers()

    def _write_carriers(self) -> None:
        carriers = {str(k): {"name": v} for k, v in sorted(self._used.items())}
        (self.root / "carriers.json").write_text(json.dumps(carriers, indent=1), encoding="utf-8")

    def close(self) -> None:
        for split, scene_id in list(self._open):
            self.close_scene(split, scene_id)
        self._write_carriers()

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
