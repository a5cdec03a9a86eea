"""One root exception with a subclass per phase.

Library errors are translated at the adapter boundary with ``raise ... from exc``
so callers see a single error path.
"""

from __future__ import annotations


class ApplianceError(Exception):
    """Root of every error the appliance raises on purpose."""


class ConfigError(ApplianceError):
    """Configuration that cannot be used: names the file, key path and line."""

    def __init__(self, message: str, problems: list[str] | None = None) -> None:
        super().__init__(message)
        self.problems = problems or [message]


class CatalogueError(ConfigError):
    """A carrier-type YAML file that cannot be used."""


class DatasetError(ApplianceError):
    """A dataset folder or file that does not follow the BOP carrier layout."""


class PluginUnavailable(ApplianceError):
    """A plugin whose key is unknown or whose optional dependency is missing."""


class InitialisationError(ApplianceError):
    """Start-up failed: a model, camera or PLC link could not be opened."""


class OperationError(ApplianceError):
    """A running component failed (camera frame, PLC write, inference)."""


class OperationTimeout(OperationError):
    """An I/O call or processing step ran past its timeout."""


class ModelError(InitialisationError):
    """A landmark model file that is missing, altered or of the wrong shape."""
