"""Argument checks the commands share: numbers in their range, and output paths checked before a
run, so that a bad path fails at once instead of losing the results at the end."""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Callable
from pathlib import Path

from appliance.errors import ApplianceError


def whole_number_in(lo: int, hi: int = sys.maxsize) -> Callable[[str], int]:
    """argparse type of a whole number in [lo, hi] (a count, a 16-bit register)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if value < lo:
            raise argparse.ArgumentTypeError(f"{value} is less than {lo}")
        if value > hi:
            raise argparse.ArgumentTypeError(f"{value} is more than {hi}")
        return value
    return parse


def number_from(lo: float, *, above: bool) -> Callable[[str], float]:
    """argparse type of a finite number at least ``lo`` (above it with ``above``)."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not (math.isfinite(value) and (value > lo if above else value >= lo)):
            raise argparse.ArgumentTypeError(f"{text} must be a number {'above' if above else 'of at least'} {lo:g}")
        return value
    return parse


positive_int = whole_number_in(1)               # a count of frames, requests, samples
positive_number = number_from(0.0, above=True)  # a duration or period
non_negative_number = number_from(0.0, above=False)  # a duration where 0 means none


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
