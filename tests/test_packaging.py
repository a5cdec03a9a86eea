"""The wheel a vehicle installs carries everything the appliance reads at run time."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    shutil.rmtree(REPO / "build", ignore_errors=True)  # as scripts/build-release does: no stale modules
    # --no-build-isolation: the build uses the locked setuptools, with no registry access
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                    "-w", str(out), str(REPO)], check=True, capture_output=True, timeout=300)
    (found,) = out.glob("carrier_appliance-*.whl")
    return found


def test_the_wheel_holds_the_catalogue_and_the_models(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    shipped = {p.relative_to(REPO).as_posix() for p in (REPO / "appliance" / "data").rglob("*") if p.is_file()}
    assert {n for n in shipped if n.endswith(".yaml")}, "no carrier type in the source tree"
    assert shipped <= names, f"missing from the wheel: {sorted(shipped - names)}"


def test_the_wheel_holds_the_web_page(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    page = {p.relative_to(REPO).as_posix() for p in (REPO / "appliance" / "diagnostics" / "web").iterdir()}
    assert {"appliance/diagnostics/web/index.html", "appliance/diagnostics/web/page.js"} <= page
    assert page <= names, f"missing from the wheel: {sorted(page - names)}"


def test_the_wheel_holds_the_label_review_page(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    page = {p.relative_to(REPO).as_posix() for p in (REPO / "appliance" / "labelling" / "web").iterdir()}
    assert {"appliance/labelling/web/review.html", "appliance/labelling/web/review.js"} <= page
    assert page <= names, f"missing from the wheel: {sorted(page - names)}"


def test_the_catalogue_command_runs_from_the_unpacked_wheel(wheel, tmp_path):
    # unpacked, the wheel is what site-packages would hold; run from elsewhere so that
    # nothing of the source tree can be found instead
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    env = {**os.environ, "PYTHONPATH": str(site)}
    done = subprocess.run([sys.executable, "-c", "from appliance.cli import main; raise SystemExit(main())",
                           "catalogue"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert f"carrier types from {site}" in done.stdout
    assert "euro_pallet" in done.stdout


def test_the_wheel_holds_every_module_of_the_appliance_and_its_plugins_and_no_other(wheel):
    # a folder that package discovery missed would fail at import on a vehicle; a module that was moved
    # (plugins/plc/modbus.py became the package plugins/plc/modbus/) must not ship in its old place as well
    names = set(zipfile.ZipFile(wheel).namelist())
    sources = {p.relative_to(REPO).as_posix() for top in ("appliance", "plugins") for p in (REPO / top).rglob("*.py")}
    assert {"plugins/plc/modbus/__init__.py", "plugins/plc/modbus/client_role.py"} <= sources
    shipped = {n for n in names if n.endswith(".py") and n.startswith(("appliance/", "plugins/"))}
    assert shipped == sources, (f"missing from the wheel: {sorted(sources - shipped)}; "
                                f"in the wheel but not in the source tree: {sorted(shipped - sources)}")
