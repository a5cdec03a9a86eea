"""The PlcLink contract: what a protocol plugin must define, what it gets by default, and how one is loaded."""

from __future__ import annotations

import inspect

import pydantic
import pytest

from appliance import registry
from appliance.commands.bench_plc import bench_one
from appliance.diagnostics.plc_tap import ResponseTap
from appliance.errors import PluginUnavailable
from appliance.plc.link import PlcLink
from appliance.plc.sim import load_protocol
from plugins.plc.modbus import ModbusLink, ModbusOptions
from plugins.plc.opcua import OpcUaLink, Options

ENTRY_POINTS = """\
[carrier_appliance.plc]
acme-modbus = third_party_plc:RelabelledModbus
no-map = third_party_plc:LinkWithoutMap
"""


@pytest.fixture
def installed_third_party(tmp_path, monkeypatch):
    """The metadata pip would install with a package that registers two PLC plugins."""
    dist = tmp_path / "acme_plc-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: acme-plc\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text(ENTRY_POINTS)
    monkeypatch.syspath_prepend(str(tmp_path))


def test_a_plugin_without_an_options_model_fails_where_it_is_defined():
    with pytest.raises(TypeError, match=r"NoModel needs a class attribute Options, the pydantic model of its "
                                        r"plc.options \(appliance/plc/link.py\), not None"):
        class NoModel(ModbusLink):
            Options = None

    class RoleLess(pydantic.BaseModel):
        host: str = "127.0.0.1"

    with pytest.raises(TypeError, match=r"NoRole: its Options model RoleLess needs a field role \(one of client, "
                                        r"server\)"):
        class NoRole(ModbusLink):
            Options = RoleLess

    class ProtocolFamily(PlcLink):  # abstract: its subclasses name their own options
        location_heading = "tag"

    assert inspect.isabstract(ProtocolFamily)


def test_a_plugin_missing_a_required_method_is_refused_by_name(installed_third_party):
    with pytest.raises(PluginUnavailable) as refused:
        load_protocol("no-map")
    text = str(refused.value)
    assert text.startswith("PLC plugin 'no-map' (third_party_plc.LinkWithoutMap) lacks ")
    assert "register_map" in text and "plc_side" not in text and "appliance/plc/link.py" in text
    from third_party_plc import LinkWithoutMap

    with pytest.raises(TypeError, match="register_map"):
        LinkWithoutMap(ModbusOptions())


def test_a_registered_class_that_is_no_plc_link_is_refused(monkeypatch):
    monkeypatch.setitem(registry.IN_TREE["plc"], "options-only", "plugins.plc.modbus:ModbusOptions")
    with pytest.raises(PluginUnavailable, match=r"PLC plugin 'options-only' \(<class 'plugins.plc.modbus.options."
                                                r"ModbusOptions'>\) is not a subclass of appliance.plc.link.PlcLink"):
        load_protocol("options-only")


def test_the_in_tree_plugins_override_the_defaults_they_do_not_fit():
    modbus, opcua = load_protocol("modbus"), load_protocol("opcua")
    assert (modbus.link_class, opcua.link_class) == (ModbusLink, OpcUaLink)
    assert (modbus.default_role, opcua.default_role) == ("client", "server")
    assert (modbus.location_heading, opcua.location_heading) == ("address", "NodeId")
    assert modbus.loopback_options(5020) == {"host": "127.0.0.1", "port": 5020}
    assert opcua.loopback_options(4841) == {"endpoint": "opc.tcp://127.0.0.1:4841/carrier-appliance"}
    assert modbus.bench_target_ms(ModbusOptions(poll_period_ms=4)) == 9.0
    assert ModbusLink({"host": "10.0.0.7", "port": 1502}).address == "10.0.0.7:1502"
    assert OpcUaLink(Options(role="client", endpoint="opc.tcp://plc:4840")).address == "opc.tcp://plc:4840"


def test_the_diagnostics_tap_reports_the_address_of_the_link_it_wraps():
    link = ModbusLink({"host": "10.0.0.7", "port": 1502})
    assert ResponseTap(link, lambda block: None).address == "10.0.0.7:1502"


@pytest.mark.parametrize("role", ["client", "server"])
async def test_a_third_party_plugin_loads_from_its_entry_point_and_serves_with_the_defaults(
        installed_third_party, role):
    protocol = load_protocol("acme-modbus")
    assert protocol.link_class.__module__ == "third_party_plc"
    assert protocol.default_role == "client" and protocol.location_heading == "address/NodeId"
    assert protocol.loopback_options(5020) == {"host": "127.0.0.1", "port": 5020}
    result = await bench_one(protocol, role, 50, {"poll_period_ms": 2})
    assert (result.missed, result.duplicated, result.mismatched, result.violations) == (0, 0, 0, [])
    assert len(result.latencies_ms) == 50 and result.target_ms is None and result.passed
    assert "no target" in "\n".join(result.lines())
