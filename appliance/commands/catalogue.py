"""``carrier-appliance catalogue``: list or check the carrier types."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from appliance.catalogue import DEFAULT_CATALOGUE_DIR, load_catalogue


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--dir", type=Path, default=None,
                   help=f"catalogue folder (default: {DEFAULT_CATALOGUE_DIR})")
    p.add_argument("--json", action="store_true", help="print the validated types as JSON")


def run(args: argparse.Namespace) -> int:
    cat = load_catalogue(args.dir)
    if args.json:
        print(json.dumps([t.model_dump(mode="json") for t in cat], indent=2))
        return 0
    print(f"{'code':>5}  {'name':<18} {'face w x h (mm)':>16} {'length':>7}  description")
    for t in cat:
        face = f"{t.face.width_mm:g} x {t.face.height_mm:g}"
        print(f"{t.code:>5}  {t.name:<18} {face:>16} {t.length_mm:>7g}  {t.description}")
    print(f"{len(cat)} carrier types from {cat.source}")
    return 0
