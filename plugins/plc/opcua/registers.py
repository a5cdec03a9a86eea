"""The OPC UA rows of ``carrier-appliance registers``: NodeId, type and meaning of every field."""

from __future__ import annotations

from appliance.plc.fields import FIELDS, RegisterRow
from appliance.plc.link import REQUEST_FIELDS, RESPONSE_FIELDS
from plugins.plc.opcua.address import BLOCK_OF, FIELD_TYPES, default_identifier
from plugins.plc.opcua.options import Options

DETECT_SIGNATURE = ("Detect(carrier_type UInt16, expected_depth Float, expected_offset Float, expected_yaw Float) "
                    "-> (result_code UInt16, valid Boolean, depth Float, offset Float, yaw Float, confidence Float)")


def node_id_text(options: Options, field: str) -> str:
    """The NodeId the PLC uses for ``field``: the fixed layout in the server role, the configured one as client."""
    if options.role == "server":
        return f"nsu={options.namespace_uri};s={default_identifier(BLOCK_OF[field], field)}"
    return options.node_id_for(BLOCK_OF[field], field)


def register_map(options: Options | dict | None = None) -> list[RegisterRow]:
    """One row per field (request block first) and, in the server role, the Detect method."""
    if not isinstance(options, Options):
        options = Options.model_validate(options or {})
    access = {"Request": "written by the PLC", "Response": "read-only for the PLC" if options.role == "server"
              else "written by the appliance"}
    rows = []
    for name in REQUEST_FIELDS + RESPONSE_FIELDS:
        info = FIELDS[name]
        block = BLOCK_OF[name]
        unit = f" [{info.unit}]" if info.unit else ""
        type_text = FIELD_TYPES[name].name
        if options.role == "client":
            type_text += " (or the PLC node's own numeric type)"
        rows.append(RegisterRow(name, block.lower(), node_id_text(options, name), info.type,
                                f"{type_text}, {access[block]}", info.meaning + unit))
    if options.role == "server":
        rows.append(RegisterRow(
            "Detect", "method", f"nsu={options.namespace_uri};s=CarrierDetection.Detect", "method",
            f"on object nsu={options.namespace_uri};s=CarrierDetection",
            DETECT_SIGNATURE + "; served in turn with variable requests; leaves the Response variables alone"))
    return rows
