"""Installed releases on a vehicle: activate a new one, keep the previous one, roll back.

The Debian package (packaging/, ``scripts/build-release``) lays releases out as::

    /opt/carrier-appliance/
        .venv -> releases/0.3.0/venv     the unit's ExecStart runs .venv/bin/carrier-appliance
        releases/0.3.0/venv/             built offline from the package's wheels by postinst
                                         (venv/.complete once the build finished)
        releases/0.3.0/etc/              /etc/carrier-appliance as it was when 0.3.0 was left
        releases/history                 one version per line, the newest activation last

A release is left (upgraded from or rolled back from) with a copy of the
configuration folder it ran with, so rolling back restores the model and settings
that release was commissioned with, not only its code. The ``.venv`` link is
switched with one rename, so the service never sees a half-switched tree.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from appliance.errors import ApplianceError

DEFAULT_ROOT = Path("/opt/carrier-appliance")
DEFAULT_CONFIG_DIR = Path("/etc/carrier-appliance")
UNIT = "carrier-appliance.service"
# The active release and the one before it are kept; older venvs are deleted.
KEEP_RELEASES = 2


class ReleaseError(ApplianceError):
    """The release tree cannot be switched as asked."""


@dataclass(frozen=True)
class Releases:
    """The release tree under ``root`` (normally /opt/carrier-appliance)."""

    root: Path

    @property
    def link(self) -> Path:
        return self.root / ".venv"

    def folder(self, version: str) -> Path:
        return self.root / "releases" / version

    def installed(self) -> list[str]:
        """Versions with a usable venv, most recently active first."""
        found = {p.parent.parent.name for p in (self.root / "releases").glob("*/venv/.complete")}
        order = [v for v in reversed(self.history()) if v in found]
        seen = list(dict.fromkeys(order))
        return seen + sorted(found - set(seen))

    def history(self) -> list[str]:
        path = self.root / "releases" / "history"
        return path.read_text().split() if path.is_file() else []

    def active(self) -> str | None:
        """The version ``.venv`` points at, None when it is missing (or a plain folder)."""
        if not self.link.is_symlink():
            return None
        return Path(os.readlink(self.link)).parent.name

    def _record(self, version: str) -> None:
        path = self.root / "releases" / "history"
        with path.open("a") as out:
            out.write(version + "\n")

    def _switch(self, version: str) -> None:
        if self.link.exists() and not self.link.is_symlink():
            raise ReleaseError(f"{self.link} is a folder (an install from a git clone?), not a release link; "
                               "move it away before installing the package")
        tmp = self.link.with_name(".venv.switching")
        if tmp.is_symlink() or tmp.exists():
            tmp.unlink()
        tmp.symlink_to(Path("releases") / version / "venv")
        tmp.replace(self.link)  # rename(2): atomic for whoever resolves .venv

    def _keep_config(self, version: str, config_dir: Path) -> None:
        """Copy the configuration folder the release ran with into its release folder."""
        if not config_dir.is_dir():
            return
        target = self.folder(version) / "etc"
        if target.exists():
            shutil.rmtree(target)
        shutil.copytree(config_dir, target, symlinks=True)

    def activate(self, version: str, config_dir: Path) -> str | None:
        """Point ``.venv`` at ``version`` (whose venv must exist), keeping the one left; returns it."""
        if not (self.folder(version) / "venv" / ".complete").exists():
            raise ReleaseError(f"release {version} has no virtual environment under {self.folder(version)}")
        previous = self.active()
        if previous is not None and previous != version:
            self._keep_config(previous, config_dir)
        self._switch(version)
        self._record(version)
        self._prune()
        return previous

    def rollback(self, config_dir: Path) -> tuple[str, str]:
        """Return to the release active before this one, with its configuration; returns (from, to)."""
        current = self.active()
        if current is None:
            raise ReleaseError(f"{self.link} does not point at a release: nothing to roll back from")
        earlier = [v for v in self.installed() if v != current]
        if not earlier:
            raise ReleaseError(f"no earlier release is installed under {self.root / 'releases'} "
                               f"(only {current})")
        target = earlier[0]
        kept = self.folder(target) / "etc"
        self._keep_config(current, config_dir)
        if kept.is_dir():
            _restore(kept, config_dir)
        self._switch(target)
        self._record(target)
        return current, target

    def _prune(self) -> None:
        for version in self.installed()[KEEP_RELEASES:]:
            # its packaged files went with the upgrade; what is left is ours: venv and kept etc
            shutil.rmtree(self.folder(version), ignore_errors=True)


def _restore(kept: Path, config_dir: Path) -> None:
    """Make ``config_dir`` hold what ``kept`` holds (files there that ``kept`` lacks are left alone)."""
    config_dir.mkdir(parents=True, exist_ok=True)
    for src in kept.rglob("*"):
        dst = config_dir / src.relative_to(kept)
        if src.is_dir():
            dst.mkdir(exist_ok=True)
        else:
            shutil.copy2(src, dst)


def restart_service() -> str:
    """Restart the unit when systemd runs this machine; says what it did."""
    if not Path("/run/systemd/system").is_dir() or shutil.which("systemctl") is None:
        return f"systemd is not running here: restart {UNIT} yourself"
    done = subprocess.run(["systemctl", "try-restart", UNIT], capture_output=True, text=True, timeout=60)
    if done.returncode != 0:
        raise ReleaseError(f"systemctl try-restart {UNIT} failed: {done.stderr.strip() or done.returncode}")
    return f"restarted {UNIT}"


def main(argv: list[str] | None = None) -> int:
    """``python -m appliance.release activate VERSION``: the package's post-install step."""
    p = argparse.ArgumentParser(prog="python -m appliance.release")
    p.add_argument("action", choices=("activate",))
    p.add_argument("version")
    p.add_argument("--root", type=Path, default=DEFAULT_ROOT)
    p.add_argument("--config-dir", type=Path, default=DEFAULT_CONFIG_DIR)
    args = p.parse_args(argv)
    try:
        previous = Releases(args.root).activate(args.version, args.config_dir)
    except (ReleaseError, OSError) as exc:
        print(f"carrier-appliance: {exc}", file=sys.stderr)
        return 1
    print(f"carrier-appliance {args.version} is active" + (f" (previous: {previous})" if previous else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
