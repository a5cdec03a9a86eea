"""``carrier-appliance preview``: a contact sheet of a dataset for a person to check.

Each sample is shown as colour and false-colour depth side by side, with the ground-truth
face corners of the requested carrier drawn and labelled in the order TL, TR, BR, BL (other
carriers in view are outlined thinly), and one line of text: image, requested type, target
or "no carrier", visible fraction, expected-pose error.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from appliance.catalogue import Catalogue, load_catalogue
from appliance.commands._args import output_file, positive_int
from appliance.dataset import DatasetReader, Sample
from appliance.errors import DatasetError

TILE_W, TILE_H = 400, 300
CORNER_COLOURS = [(255, 60, 60), (60, 220, 60), (60, 140, 255), (255, 220, 40)]  # RGB: TL, TR, BR, BL
NAMES = ["TL", "TR", "BR", "BL"]
DEPTH_MAX_MM = 5000.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", type=Path, help="dataset folder (BOP layout)")
    p.add_argument("--split", help="split to show (default: the first)")
    p.add_argument("--count", type=positive_int, default=12, help="number of samples, spread over the split (default 12)")
    p.add_argument("--out", type=Path, help="PNG to write (default DATASET/preview.png)")
    p.add_argument("--catalogue", type=Path, help="carrier type folder (default: the built-in carrier_types/)")


def run(args: argparse.Namespace) -> int:
    out = args.out or args.dataset / "preview.png"
    if out.suffix.lower() != ".png":
        raise DatasetError(f"--out {out}: expected a file name ending in .png")
    output_file(out, "--out")
    catalogue = load_catalogue(args.catalogue)
    out = write_contact_sheet(args.dataset, out, args.split, args.count, catalogue)
    print(f"wrote {out}")
    return 0


def false_colour_depth(depth_mm: np.ndarray, max_mm: float = DEPTH_MAX_MM) -> np.ndarray:
    """RGB image of a depth map (near: blue, far: red, no depth: black)."""
    v = np.clip(depth_mm / max_mm * 255.0, 0, 255).astype(np.uint8)
    img = cv2.cvtColor(cv2.applyColorMap(v, cv2.COLORMAP_TURBO), cv2.COLOR_BGR2RGB)
    img[depth_mm <= 0] = 0
    return img


def _fit(img: np.ndarray) -> tuple[np.ndarray, float, int, int]:
    h, w = img.shape[:2]
    k = min(TILE_W / w, TILE_H / h)
    small = cv2.resize(img, (round(w * k), round(h * k)), interpolation=cv2.INTER_AREA)
    tile = np.full((TILE_H, TILE_W, 3), 24, np.uint8)
    oy, ox = (TILE_H - small.shape[0]) // 2, (TILE_W - small.shape[1]) // 2
    tile[oy:oy + small.shape[0], ox:ox + small.shape[1]] = small
    return tile, k, ox, oy


def _draw_carriers(tile: np.ndarray, sample: Sample, k: float, ox: int, oy: int) -> None:
    intr = sample.frame.intrinsics
    target = sample.request.target if sample.request is not None else None
    for i, c in enumerate(sample.carriers):
        pts_cam = c.model_to_camera.apply(c.carrier_type.landmarks_model())
        if np.any(pts_cam[:, 2] <= 0):
            continue
        px = intr.project(pts_cam) * k + np.array([ox, oy])
        poly = np.round(px * 4).astype(np.int32)
        if i != target:
            cv2.polylines(tile, [poly], True, (200, 200, 200), 1, cv2.LINE_AA, shift=2)
            continue
        cv2.polylines(tile, [poly], True, (255, 255, 255), 1, cv2.LINE_AA, shift=2)
        for j, (u, v) in enumerate(px):
            cv2.circle(tile, (round(u * 4), round(v * 4)), 12, CORNER_COLOURS[j], 2, cv2.LINE_AA, shift=2)
            du = -22 if j in (0, 3) else 6
            dv = -5 if j in (0, 1) else 14
            cv2.putText(tile, NAMES[j], (round(u) + du, round(v) + dv), cv2.FONT_HERSHEY_SIMPLEX, 0.42,
                        CORNER_COLOURS[j], 1, cv2.LINE_AA)


def sample_tiles(sample: Sample) -> np.ndarray:
    """Colour and false-colour depth of one sample, side by side, annotated."""
    colour, k, ox, oy = _fit(sample.frame.color)
    depth, _, _, _ = _fit(false_colour_depth(sample.frame.depth_mm()))
    for t in (colour, depth):
        _draw_carriers(t, sample, k, ox, oy)
    r = sample.request
    ref = sample.ref
    if r is None:
        text = "no request"
    elif r.target is None:
        text = f"{r.carrier_type}: NO CARRIER"
    else:
        vis = sample.carriers[r.target].visible_fraction
        err = r.expected.minus(sample.true_pose())  # type: ignore[arg-type]
        text = (f"{r.carrier_type} vis {vis if vis is not None else float('nan'):.2f} "
                f"exp err {err.depth_mm:+.0f},{err.offset_mm:+.0f}mm {err.yaw_deg:+.1f}d")
    pair = np.hstack([colour, depth])
    bar = np.full((20, pair.shape[1], 3), 0, np.uint8)
    w, h = sample.frame.intrinsics.width, sample.frame.intrinsics.height
    cv2.putText(bar, f"{ref.scene_id}/{ref.im_id} {w}x{h}  {text}", (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                (255, 255, 255), 1, cv2.LINE_AA)
    return np.vstack([bar, pair])


def write_contact_sheet(dataset: Path, out: Path, split: str | None, count: int, catalogue: Catalogue,
                        columns: int = 2) -> Path:
    reader = DatasetReader(dataset, catalogue)
    splits = reader.splits()
    if not splits:
        raise DatasetError(f"{dataset}: no splits with scenes found")
    split = split or splits[0]
    refs = reader.refs(split)
    if not refs:
        raise DatasetError(f"{dataset}/{split}: no images")
    count = max(1, min(count, len(refs)))
    picks = [refs[int(i)] for i in np.linspace(0, len(refs) - 1, count).round().astype(int)]
    tiles = [sample_tiles(reader.load(ref)) for ref in picks]
    while len(tiles) % columns:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.hstack(tiles[i:i + columns]) for i in range(0, len(tiles), columns)]
    sheet = np.vstack(rows)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        written = cv2.imwrite(str(out), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    except cv2.error as exc:  # e.g. a name without an image extension
        raise DatasetError(f"{out}: could not be written: {exc.err}") from exc
    if not written:
        raise DatasetError(f"{out}: could not be written")
    return out
