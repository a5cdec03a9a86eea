"""Plugin registry: in-tree plugins listed explicitly, third-party ones from entry points.

Plugins are imported lazily; a missing optional dependency becomes an error
that names what to install, never "unknown type".
"""

from __future__ import annotations

import importlib
from importlib.metadata import entry_points
from typing import Any

from appliance.errors import PluginUnavailable

# kind -> key -> "module:Class"
IN_TREE: dict[str, dict[str, str]] = {
    "cameras": {
        "synthetic": "plugins.cameras.synthetic:SyntheticCamera",
        "dataset": "plugins.cameras.dataset:DatasetCamera",
        "realsense": "plugins.cameras.realsense:RealSenseCamera",
        "realsense-playback": "plugins.cameras.realsense_playback:RealSensePlaybackCamera",
    },
    "plc": {
        "modbus": "plugins.plc.modbus:ModbusLink",
        "opcua": "plugins.plc.opcua:OpcUaLink",
    },
    "detectors": {
        "onnx": "plugins.detectors.onnx_landmarks:OnnxLandmarkDetector",
    },
}

ENTRY_POINT_GROUP = "carrier_appliance.{kind}"


def available(kind: str) -> list[str]:
    keys = set(IN_TREE.get(kind, {}))
    keys.update(ep.name for ep in entry_points(group=ENTRY_POINT_GROUP.format(kind=kind)))
    return sorted(keys)


def load(kind: str, key: str) -> Any:
    """The plugin class for ``key``; raises PluginUnavailable with the reason."""
    target = IN_TREE.get(kind, {}).get(key)
    if target is None:
        for ep in entry_points(group=ENTRY_POINT_GROUP.format(kind=kind)):
            if ep.name == key:
                target = ep.value
                break
    if target is None:
        raise PluginUnavailable(f"no {kind} plugin {key!r}; available: {', '.join(available(kind))}")
    module_name, _, attr = target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        missing = exc.name or "?"
        raise PluginUnavailable(
            f"{kind} plugin {key!r} needs the Python package {missing!r}, which is not installed "
            f"(pip install 'carrier-appliance' installs the runtime dependencies; "
            f"training needs 'carrier-appliance[train]')") from exc
    return getattr(module, attr)
