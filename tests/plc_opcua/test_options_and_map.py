"""Options validation, NodeId parsing, response write order, register rows and make-cert (no sockets)."""

from __future__ import annotations

import math
import stat

import pytest
from asyncua import ua
from cryptography import x509

from appliance.cli import main as cli_main
from appliance.commands.make_cert import create_certificate
from appliance.plc.link import ResponseBlock, StatusBits
from appliance.plc.sim import load_protocol
from plugins.plc.opcua import Options, register_map
from plugins.plc.opcua.address import parse_node_id, response_write_groups, to_variant
from plugins.plc.opcua.security import certificate_uris

pytestmark = pytest.mark.timeout(30)


def test_defaults_are_the_spec_address_space():
    o = Options()
    assert o.role == "server" and o.effective_endpoint == "opc.tcp://0.0.0.0:4840/carrier-appliance"
    assert o.node_id_for("Request", "control") == "nsu=urn:carrier-appliance;s=CarrierDetection.Request.control"
    assert Options(role="client", port=4841).effective_endpoint == "opc.tcp://127.0.0.1:4841"


@pytest.mark.parametrize("settings, problem", [
    ({"security_mode": "Sign"}, "needs certificate"),
    ({"certificate": "c.der"}, "go together"),
    ({"certificate": "c.der", "private_key": "k.pem"}, "trust_dir"),
    ({"role": "client", "allow_unencrypted": False}, "contradicts"),
    ({"allow_unencrypted": False}, "no endpoint"),
    ({"allow_anonymous": False}, "needs username"),
    ({"username": "u"}, "go together"),
    ({"password_env": "A", "password_credential": "B", "username": "u"}, "not both"),
    ({"node_ids": {"bogus": "ns=1;i=1"}}, "unknown field"),
    ({"node_ids": {"control": "ns=x;i=1"}}, "ns=<index>"),
    ({"node_id_pattern": "ns=2;s={nope}"}, "node_id_pattern"),
    ({"endpoint": "http://plc"}, "opc.tcp"),
    ({"timeout": 5}, "Extra inputs"),
])
def test_bad_options_name_the_problem(settings, problem):
    with pytest.raises(ValueError, match=problem):
        Options(**settings)


def test_node_id_forms():
    spec = parse_node_id("nsu=urn:plc;s=\"DB\".\"Request\".\"control\"")
    assert spec.resolve(["http://opcfoundation.org/UA/", "urn:x", "urn:plc"]) == ua.NodeId(
        "\"DB\".\"Request\".\"control\"", 2)
    assert parse_node_id("ns=3;i=1012").resolve([]) == ua.NodeId(1012, 3)
    with pytest.raises(LookupError, match="urn:plc"):
        spec.resolve(["http://opcfoundation.org/UA/"])
    for bad in ("", "nsu=urn:plc", "ns=2;x=1", "s"):
        with pytest.raises(ValueError):
            parse_node_id(bad)


def test_values_go_out_in_the_nodes_own_type():
    assert to_variant("response_id", 40000, ua.VariantType.Int16) == ua.Variant(40000 - 65536, ua.VariantType.Int16)
    assert to_variant("depth", 1.5, ua.VariantType.Double) == ua.Variant(1.5, ua.VariantType.Double)
    with pytest.raises(ValueError, match="does not fit"):
        to_variant("status", 300, ua.VariantType.Byte)
    with pytest.raises(ValueError, match="String"):
        to_variant("status", 1, ua.VariantType.String)


def test_status_announces_after_the_values_and_releases_before_them():
    busy = ResponseBlock(status=StatusBits.READY | StatusBits.BUSY, response_id=4, result_seq=7)
    done = ResponseBlock(status=StatusBits.READY | StatusBits.DONE | StatusBits.VALID, response_id=5, depth=1.0,
                         offset=2.0, yaw=3.0, confidence=0.5, result_seq=8)
    # a result: values, then result_seq and status
    assert response_write_groups(busy, done) == [[], ["response_id", "depth", "offset", "yaw", "confidence"],
                                                 ["result_seq", "status"]]
    # a new request clears VALID before the values turn NaN
    nxt = ResponseBlock(status=StatusBits.READY | StatusBits.BUSY, response_id=5, result_seq=8)
    assert response_write_groups(done, nxt) == [["status"], ["depth", "offset", "yaw", "confidence"], []]
    # nothing written yet: everything, status last
    first = response_write_groups(None, busy)
    assert first[0] == [] and first[2] == ["result_seq", "status"] and "heartbeat" in first[1]
    assert math.isnan(nxt.depth)


def test_register_rows_for_both_roles():
    server = register_map(Options())
    assert server[0].location == "nsu=urn:carrier-appliance;s=CarrierDetection.Request.control"
    assert server[-1].field == "Detect" and "result_code UInt16" in server[-1].meaning
    client = register_map({"role": "client", "node_id_pattern": 'ns=3;s="CarrierDB"."{block}"."{field}"',
                           "node_ids": {"status": "ns=3;i=77"}})
    by_field = {r.field: r for r in client}
    assert by_field["depth"].location == 'ns=3;s="CarrierDB"."Response"."depth"'
    assert by_field["status"].location == "ns=3;i=77" and "Detect" not in by_field
    protocol = load_protocol("opcua")  # OpcUaLink overrides the PlcLink defaults that do not fit it
    assert protocol.location_heading == "NodeId" and protocol.bench_target_ms(Options()) == 20.0
    assert protocol.default_role == "server"


def test_make_cert_writes_a_certificate_with_the_uri_and_a_private_key(tmp_path, capsys):
    rc = cli_main(["make-cert", "--out", str(tmp_path), "--uri", "urn:carrier-appliance:agv-07",
                   "--dns", "agv-07", "--ip", "127.0.0.1", "--days", "30", "--basename", "agv"])
    assert rc == 0
    cert = x509.load_der_x509_certificate((tmp_path / "agv.der").read_bytes())
    assert certificate_uris(cert) == ["urn:carrier-appliance:agv-07"]
    usage = cert.extensions.get_extension_for_class(x509.KeyUsage).value
    assert usage.digital_signature and usage.key_encipherment and usage.data_encipherment
    assert stat.S_IMODE((tmp_path / "agv.key.pem").stat().st_mode) == 0o600
    assert "urn:carrier-appliance:agv-07" in capsys.readouterr().out
    # existing files are kept unless --force
    assert cli_main(["make-cert", "--out", str(tmp_path), "--basename", "agv"]) == 2
    with pytest.raises(Exception, match="not a URI"):
        create_certificate("no-uri")


def test_what_make_cert_says_to_configure_validates(tmp_path, capsys):
    out = tmp_path / "pki: site #1"  # YAML-significant characters in the path
    assert cli_main(["make-cert", "--out", str(out), "--days", "30"]) == 0
    printed = capsys.readouterr().out
    hint = printed[printed.index("\nplc:\n") + 1:]
    config = tmp_path / "config.yaml"
    config.write_text(hint)
    assert cli_main(["validate-config", str(config)]) == 0, capsys.readouterr()
    assert "plc      opcua" in capsys.readouterr().out
    assert (out / "trusted").is_dir()  # the trust folder it names exists
