"""Argument checks the commands share: counts, and output paths checked before a run, so that a bad
path fails at once instead of losing the results at the end."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from appliance.errors import ApplianceError


def positive_int(text: str) -> int:
    """argparse type of a count that must be at least 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} is less than 1")
    return value


def output_file(path: Path, option: str) -> Path:
    """Check an output file before the run, so that a bad path cannot lose its results; makes missing folders."""
    if path.is_dir():
        raise ApplianceError(f"{option} {path}: is a folder, expected a file name")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ApplianceError(f"{option} {path}: cannot make folder {exc.filename or path}: {exc.strerror or exc}") from exc
    if not os.access(path if path.exists() else path.parent, os.W_OK):
        raise ApplianceError(f"{option} {path}: not writable")
    return path


def output_folder(path: Path, option: str) -> Path:
    """Check (and make) an output folder before the run."""
    if path.exists() and not path.is_dir():
        raise ApplianceError(f"{option} {path}: exists and is not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ApplianceError(f"{option} {path}: cannot make folder {exc.filename or path}: {exc.strerror or exc}") from exc
    if not os.access(path, os.W_OK):
        raise ApplianceError(f"{option} {path}: not writable")
    return path
