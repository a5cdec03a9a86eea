"""Arguments shared by ``registers``, ``plc-sim`` and ``bench-plc``: which protocol, which options.

The options come from the ``plc`` section of a configuration file (validated by
appliance.config and the plugin's own ``Options`` model), then ``--role``,
``--host``, ``--port`` and ``--set key=value`` replace single keys.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import yaml

from appliance.errors import ConfigError
from appliance.plc.sim import ProtocolPlugin, load_protocol


def add_protocol_arguments(p: argparse.ArgumentParser, *, protocol_default: str | None = None) -> None:
    p.add_argument("--config", type=Path, default=None,
                   help="configuration file whose `plc` section gives protocol and options")
    p.add_argument("--protocol", default=protocol_default,
                   help="PLC protocol plugin (modbus, opcua); default: the configuration's, else modbus")
    p.add_argument("--role", choices=("client", "server"), default=None,
                   help="the APPLIANCE's role (as in its configuration); default: the configuration's")
    p.add_argument("--host", default=None, help="replace options.host")
    p.add_argument("--port", type=int, default=None, help="replace options.port")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="replace one option (YAML value), e.g. --set word_order=CDAB --set unit_id=2; repeatable")


def parse_overrides(items: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE")
        try:
            out[key.strip()] = yaml.safe_load(value) if value.strip() else ""
        except yaml.YAMLError as exc:
            raise ConfigError(f"--set {item!r}: value is not valid YAML: {exc}") from exc
    return out


def config_plc_section(path: Path | None) -> tuple[str | None, Any]:
    """(plugin key, options model) of a configuration file's ``plc`` section.

    Only that section is validated (with appliance.config's model, problems named
    by key path and line), so a PLC map prints even where other sections name
    parts that this machine lacks.
    """
    if path is None:
        return None, None
    import pydantic

    from appliance.config import PlcSettings
    from appliance.yamlio import read_located, validation_problems

    doc = read_located(path)
    data = doc.data if doc.data is not None else {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}:1: the configuration must be a mapping of keys")
    section = data.get("plc") or {}
    try:
        plc = PlcSettings.model_validate(section, context={"base_dir": Path(path).resolve().parent})
    except pydantic.ValidationError as exc:
        problems = validation_problems(exc, doc, prefix=("plc",))
        raise ConfigError(f"{path}: invalid plc section:\n  " + "\n  ".join(problems), problems) from exc
    return plc.plugin, plc.options


def resolve(args: argparse.Namespace) -> tuple[ProtocolPlugin, Any]:
    """The protocol and its validated options from ``--config`` and the overrides."""
    plugin, options = config_plc_section(args.config)
    name = args.protocol or plugin or "modbus"
    if plugin is not None and args.protocol and args.protocol != plugin:
        options = None  # the file's options belong to another protocol
    protocol = load_protocol(name)
    overrides = parse_overrides(args.overrides)
    for key in ("role", "host", "port"):
        if getattr(args, key, None) is not None:
            overrides[key] = getattr(args, key)
    return protocol, protocol.options(options, **overrides)
