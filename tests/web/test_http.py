"""The HTTP endpoint of a running service (aiohttp over loopback): JSON, health, metrics, live views,
the test request, the result log and the token."""

from __future__ import annotations

import asyncio
import base64
import csv
import io
import json
import logging
from datetime import datetime

import cv2
import numpy as np
import pytest
from service_parts import STAND_IN_DELTA, PatternCamera, StandInPipeline, make_config
from web_parts import web_config, web_service

from appliance.catalogue import load_catalogue
from appliance.config import HttpStatusSettings, MountingSettings, load_config
from appliance.diagnostics.live import LiveView
from appliance.domain import Pose, ResultCode, RGBDFrame
from appliance.errors import ConfigError, InitialisationError
from appliance.geometry import CameraIntrinsics, project_landmarks
from appliance.loopback import free_loopback_port
from appliance.plc.link import StatusBits
from appliance.service import Service
from plugins.plc.modbus import ModbusLink, ModbusPlcServer

TOKEN = "0123456789abcdef0123"


async def _raw(port: int, data: bytes) -> bytes:
    reader, writer = await asyncio.wait_for(asyncio.open_connection("127.0.0.1", port), 5)
    writer.write(data)
    await writer.drain()
    answer = await asyncio.wait_for(reader.read(), 10)
    writer.close()
    await writer.wait_closed()
    return answer


async def _start_error(config) -> str:
    """The InitialisationError a service with ``config`` stops with at start (a real PLC side is up)."""
    side = ModbusPlcServer({"role": "client", "host": "127.0.0.1", "port": 0})
    await side.open()
    try:
        link = ModbusLink({"role": "client", "host": "127.0.0.1", "port": side.port, "poll_period_ms": 2})
        service = Service(config, camera=PatternCamera(), pipeline=StandInPipeline(), link=link)
        with pytest.raises(InitialisationError) as refused:
            await asyncio.wait_for(service.run(), 30)
    finally:
        await side.close()
    return str(refused.value)


async def test_status_healthz_metrics_and_images_of_a_running_service(tmp_path, known_type):
    async with web_service(tmp_path) as (service, plc, client, url):
        block = await plc.single_shot(known_type, Pose(1500.0, 0.0, 0.0))
        assert block.result_code == ResultCode.OK
        async with client.get(f"{url}/status") as r:
            assert r.status == 200 and r.headers["Content-Type"].startswith("application/json")
            doc = await r.json()
        assert doc["state"] == "ready" and doc["ready"] and doc["requests_total"] == 1
        assert datetime.fromisoformat(doc["time"]).tzinfo is not None and datetime.fromisoformat(doc["started"])
        last = doc["last_results"][0]
        assert last["request_id"] == block.response_id and last["code"] == "OK" and last["source"] == "plc"
        assert datetime.fromisoformat(last["time"]) and last["image"].endswith(f"-r{block.response_id:05d}-ok.jpg")
        assert doc["request_rate_per_min"] == 1.0 and len(doc["model"]["sha256"]) == 64
        assert doc["camera"]["device"] == {}  # the pattern camera is no device
        async with client.get(f"{url}/healthz") as r:
            assert r.status == 200 and (await r.json())["ready"] is True
        async with client.get(f"{url}/metrics") as r:
            assert r.status == 200 and "carrier_appliance_requests_total 1.0" in await r.text()
        for _ in range(200):  # the image is written off the request path
            if service.stats.images_written:
                break
            await asyncio.sleep(0.02)
        async with client.get(f"{url}/images/latest.jpg") as r:
            assert r.status == 200 and (await r.read())[:2] == b"\xff\xd8"
        async with client.get(f"{url}/images/{last['image']}") as r:
            assert r.status == 200
        async with client.get(f"{url}/images/") as r:
            assert await r.json() == [last["image"]]
        assert (await client.get(f"{url}/images/..%2F..%2Fetc%2Fpasswd")).status == 404
        assert (await client.get(f"{url}/nothing")).status == 404
        assert (await client.post(f"{url}/status")).status == 405
        async with client.head(f"{url}/status") as r:
            assert r.status == 200 and await r.read() == b""
        async with client.get(f"{url}/status", headers={"Host": "evil.example:9180"}) as r:
            assert r.status == 421 and "by its IP address" in await r.text()  # DNS rebinding finds nothing
        async with client.get(f"{url}/healthz", headers={"Host": "localhost:9180"}) as r:
            assert r.status == 200
        port = service.http.bound_port
        assert b" 400 " in (await _raw(port, b"\x00\x01garbage\r\n\r\n")).split(b"\r\n")[0] + b" "


class _HashedPipeline(StandInPipeline):
    """A stand-in serving a model file with this sha256."""

    def __init__(self, sha256: str) -> None:
        super().__init__()
        self.sha256 = sha256

    def model_sha256(self) -> str | None:
        return self.sha256


async def test_the_model_hash_is_the_one_serving_now_after_a_reload(tmp_path):
    pipeline = _HashedPipeline("ab" * 32)
    async with web_service(tmp_path, pipeline=pipeline) as (service, plc, client, url):
        async with client.get(f"{url}/status") as r:
            assert (await r.json())["model"]["sha256"] == "ab" * 32
        service.requests.use_pipeline(_HashedPipeline("cd" * 32))
        async with client.get(f"{url}/status") as r:
            assert (await r.json())["model"]["sha256"] == "cd" * 32  # as a SIGHUP reload swaps it
        service.requests.use_pipeline(pipeline)


async def test_healthz_is_503_with_the_reason_while_the_camera_is_down(tmp_path):
    camera = PatternCamera()
    async with web_service(tmp_path, camera=camera) as (service, plc, client, url):
        camera.unplugged.set()
        for _ in range(300):
            async with client.get(f"{url}/healthz") as r:
                if r.status == 503:
                    doc = await r.json()
                    break
            await asyncio.sleep(0.02)
        assert r.status == 503 and doc["ready"] is False
        assert doc["reason"].startswith("CAMERA_FAULT: camera pattern is not streaming"), doc
        camera.unplugged.clear()
        for _ in range(500):
            async with client.get(f"{url}/healthz") as r:
                if r.status == 200:
                    break
            await asyncio.sleep(0.02)
        assert r.status == 200


async def test_routes_of_parts_switched_off_are_absent(tmp_path):
    async with web_service(tmp_path, images=False, result_log=False, metrics=False) as (service, plc, client, url):
        for path in ("/metrics", "/images/latest.jpg", "/results", "/results.csv"):
            assert (await client.get(url + path)).status == 404, path
        async with client.get(f"{url}/status") as r:
            assert "result_log" not in await r.json()


async def test_live_views_are_the_newest_frame_and_the_overlay_is_the_projected_face(tmp_path, known_type):
    async with web_service(tmp_path) as (service, plc, client, url):
        async with client.get(f"{url}/live/colour.jpg") as r:
            assert r.status == 200 and r.content_type == "image/jpeg"
            colour = cv2.imdecode(np.frombuffer(await r.read(), np.uint8), cv2.IMREAD_COLOR)
        async with client.get(f"{url}/live/depth.jpg") as r:
            assert r.status == 200 and r.content_type == "image/jpeg"
            depth = cv2.imdecode(np.frombuffer(await r.read(), np.uint8), cv2.IMREAD_COLOR)
        assert colour.shape == depth.shape == (48, 64, 3)  # the pattern camera's frame size
        query = {"carrier_type": str(known_type), "depth_mm": "1500", "offset_mm": "100", "yaw_deg": "2"}
        async with client.get(f"{url}/overlay", params=query) as r:
            assert r.status == 200
            geometry = await r.json()
        carrier = load_catalogue().by_code(known_type)
        frame = service.hub.latest
        px = project_landmarks(Pose(1500.0, 100.0, 2.0), carrier.face.width_mm, carrier.face.height_mm,
                               service.vehicle_from_camera.inverse(), frame.intrinsics)
        assert np.allclose(geometry["outline"], px, atol=0.06) and (geometry["width"], geometry["height"]) == (64, 48)
        x0, y0, x1, y1 = geometry["roi"]
        assert 0 <= x0 < x1 <= 63 and 0 <= y0 < y1 <= 47
        async with client.get(f"{url}/overlay", params={**query, "depth_mm": "far"}) as r:
            assert r.status == 400 and "depth_mm='far' is not a number" in await r.text()
        async with client.get(f"{url}/overlay", params={**query, "carrier_type": "999"}) as r:
            assert r.status == 400 and "carrier_type 999 is not in the catalogue" in await r.text()
        async with client.get(f"{url}/carriers") as r:
            assert {c["code"] for c in await r.json()} == {c.code for c in load_catalogue()}


async def test_a_live_view_is_encoded_once_per_frame_and_at_most_five_times_a_second():
    intr = CameraIntrinsics(64, 48, 40.0, 40.0, 31.5, 23.5)
    frames = [RGBDFrame(np.zeros((48, 64, 3), np.uint8), np.full((48, 64), 1500, np.uint16), intr, frame_number=n)
              for n in (1, 2)]
    current = [frames[0]]
    view = LiveView(lambda: (current[0], MountingSettings().vehicle_from_camera()))
    first = [await view.image("colour") for _ in range(10)]
    assert view.encodings == 1 and len(set(first)) == 1
    current[0] = frames[1]  # a new frame within MIN_ENCODE_INTERVAL_S: the cached image still serves
    await view.image("colour")
    assert view.encodings == 1
    await asyncio.gather(*(view.image("depth") for _ in range(5)))  # pages asking at once share one encoding
    assert view.encodings == 2


async def test_without_commissioning_the_form_is_absent_and_the_test_request_is_refused(tmp_path, known_type):
    async with web_service(tmp_path) as (service, plc, client, url):
        async with client.get(f"{url}/") as r:
            page = await r.text()
        assert r.status == 200 and 'id="live-colour"' in page and 'id="test-request"' not in page
        async with client.post(f"{url}/test-request", json={"carrier_type": known_type, "depth_mm": 1500}) as r:
            assert r.status == 403 and "diagnostics.http.commissioning" in await r.text()
        assert service.stats.last_results.maxlen and not service.stats.last_results


async def test_a_test_request_runs_the_pipeline_and_is_listed_and_logged_but_not_sent_to_the_plc(tmp_path, known_type):
    async with web_service(tmp_path, commissioning=True) as (service, plc, client, url):
        async with client.get(f"{url}/") as r:
            assert 'id="test-request"' in await r.text()
        seq = service.exchange.handshake.response.result_seq
        async with client.post(f"{url}/test-request", json={"carrier_type": known_type, "depth_mm": 1500,
                                                            "offset_mm": 10, "yaw_deg": 1}) as r:
            assert r.status == 200
            answer = await r.json()
        assert answer["code"] == "OK" and answer["source"] == "page" and answer["request_id"] == 0
        assert answer["measured"] == {"depth_mm": 1500 + STAND_IN_DELTA.depth_mm,
                                      "offset_mm": 10 + STAND_IN_DELTA.offset_mm, "yaw_deg": 1 + STAND_IN_DELTA.yaw_deg}
        assert service.exchange.handshake.response.result_seq == seq and service.stats.requests_total == 0
        async with client.get(f"{url}/status") as r:
            assert (await r.json())["last_results"][0]["source"] == "page"
        for body, problem in (({"carrier_type": known_type}, "depth_mm: Field required"),
                              ({"carrier_type": known_type, "depth_mm": "deep"}, "depth_mm: Input should be a valid number"),
                              ({"carrier_type": known_type, "depth_mm": 1500, "speed": 1}, "speed: Extra inputs")):
            async with client.post(f"{url}/test-request", json=body) as r:
                assert r.status == 400 and problem in await r.text(), body
        async with client.post(f"{url}/test-request", data="carrier_type=1&depth_mm=1500",
                               headers={"Content-Type": "application/x-www-form-urlencoded"}) as r:
            assert r.status == 415  # a cross-site form cannot start a detection
        async with client.post(f"{url}/test-request", json={"carrier_type": 999, "depth_mm": 1500}) as r:
            assert (await r.json())["code"] == "UNKNOWN_CARRIER_TYPE"
        for _ in range(200):
            if service.results.written >= 2:
                break
            await asyncio.sleep(0.02)
        async with client.get(f"{url}/results") as r:
            logged = await r.json()
        assert [e["code"] for e in logged] == ["UNKNOWN_CARRIER_TYPE", "OK"]
        assert all(e["source"] == "page" for e in logged)


async def test_result_log_holds_what_the_plc_got_and_downloads_as_csv(tmp_path, known_type):
    async with web_service(tmp_path) as (service, plc, client, url):
        ok = await plc.single_shot(known_type, Pose(1500.0, 0.0, 0.0))
        bad = await plc.single_shot(known_type, Pose(90000.0, 0.0, 0.0))  # the handshake answers it
        assert ok.status & StatusBits.VALID and bad.result_code == ResultCode.BAD_REQUEST
        for _ in range(200):
            if service.results.written >= 2:
                break
            await asyncio.sleep(0.02)
        async with client.get(f"{url}/results", params={"limit": "5"}) as r:
            newest, older = await r.json()
        assert newest["code"] == "BAD_REQUEST" and newest["request_id"] == bad.response_id
        assert older["code"] == "OK" and older["found"]["depth_mm"] == 1500 + STAND_IN_DELTA.depth_mm
        assert older["expected"] == {"depth_mm": 1500.0, "offset_mm": 0.0, "yaw_deg": 0.0}
        assert older["image"].endswith("-ok.jpg") and datetime.fromisoformat(older["time"])
        async with client.get(f"{url}/results.csv") as r:
            assert r.status == 200 and "attachment" in r.headers["Content-Disposition"]
            rows = list(csv.DictReader(io.StringIO(await r.text())))
        assert [row["code"] for row in rows] == ["OK", "BAD_REQUEST"]
        assert float(rows[0]["found_depth_mm"]) == 1503.0 and rows[0]["valid"] == "True" and rows[1]["found_depth_mm"] == ""
    lines = (tmp_path / "results.jsonl").read_text().splitlines()
    assert [json.loads(line)["request_id"] for line in lines] == [ok.response_id, bad.response_id]


async def test_a_result_log_that_cannot_be_written_is_one_warning_and_the_plc_is_answered(tmp_path, known_type, caplog):
    (tmp_path / "results.jsonl").mkdir()  # as good as a full disk: every write fails
    caplog.set_level(logging.INFO, logger="appliance.diagnostics.result_log")
    async with web_service(tmp_path) as (service, plc, client, url):
        for _ in range(3):
            block = await plc.single_shot(known_type, Pose(1500.0, 0.0, 0.0))
            assert block.result_code == ResultCode.OK and block.status & StatusBits.READY
            for _ in range(200):
                if service.results.dropped + service.results.written >= block.response_id:
                    break
                await asyncio.sleep(0.02)
        assert service.results.dropped == 3
        (tmp_path / "results.jsonl").rmdir()  # space again
        await plc.single_shot(known_type, Pose(1500.0, 0.0, 0.0))
        for _ in range(200):
            if service.results.written:
                break
            await asyncio.sleep(0.02)
        async with client.get(f"{url}/status") as r:
            assert (await r.json())["result_log"] == {"path": str(tmp_path / "results.jsonl"), "written": 1,
                                                      "dropped": 3}
    messages = [r.getMessage() for r in caplog.records]
    assert sum("cannot write" in m for m in messages) == 1 and sum("written again" in m for m in messages) == 1


def test_bound_wider_without_a_token_file_the_configuration_is_refused(tmp_path):
    path = tmp_path / "appliance.yaml"
    path.write_text("diagnostics:\n  http: {enabled: true, host: 0.0.0.0}\n")
    with pytest.raises(ConfigError) as refused:
        load_config(path)
    (problem,) = refused.value.problems
    assert f"{path}:2: diagnostics.http.token_file: host 0.0.0.0 is reachable from other machines" in problem
    path.write_text("diagnostics:\n  http: {enabled: false, host: 0.0.0.0}\n")
    load_config(path)  # switched off: nothing listens


@pytest.mark.parametrize(("mode", "content", "problem"), [
    (0o644, TOKEN, "has mode 0644: others could read the token"),
    (0o600, "short", "at least 16 characters"),
    (0o600, None, "No such file or directory"),
])
async def test_a_token_file_others_can_read_or_too_short_stops_the_start(tmp_path, mode, content, problem):
    token = tmp_path / "token"
    if content is not None:
        token.write_text(content + "\n")
        token.chmod(mode)
    assert problem in await _start_error(web_config(tmp_path, host="127.0.0.1", token_file=token))


async def test_with_a_token_only_requests_that_carry_it_are_served_and_refusals_log_once(tmp_path, caplog):
    token = tmp_path / "token"
    token.write_text(TOKEN + "\n")
    token.chmod(0o600)
    caplog.set_level(logging.WARNING, logger="appliance.diagnostics.auth")
    async with web_service(tmp_path, token_file=token) as (service, plc, client, url):
        for _ in range(20):
            async with client.get(f"{url}/status") as r:
                assert r.status == 401 and r.headers["WWW-Authenticate"].startswith("Basic")
        async with client.get(f"{url}/status", headers={"Authorization": "Bearer wrong-token-0123456789"}) as r:
            assert r.status == 401
        async with client.get(f"{url}/status", headers={"Authorization": f"Bearer {TOKEN}"}) as r:
            assert r.status == 200
        basic = base64.b64encode(f"engineer:{TOKEN}".encode()).decode()
        async with client.get(f"{url}/live/colour.jpg", headers={"Authorization": f"Basic {basic}"}) as r:
            assert r.status == 200
        wrong = base64.b64encode(b"engineer:not-the-token-at-all").decode()
        async with client.get(f"{url}/healthz", headers={"Authorization": f"Basic {wrong}"}) as r:
            assert r.status == 401
        assert service.http.auth.refused == 22
    refusals = [r for r in caplog.records if "without the right token" in r.getMessage()]
    assert len(refusals) == 1


async def test_a_port_in_use_is_one_clear_start_error(tmp_path):
    port = free_loopback_port()
    blocker = await asyncio.start_server(lambda r, w: None, "127.0.0.1", port)
    try:
        assert f"cannot listen on 127.0.0.1:{port}" in await _start_error(web_config(tmp_path, port=port))
    finally:
        blocker.close()
        await blocker.wait_closed()


def test_http_settings_built_in_code_check_the_bind_too():
    with pytest.raises(ValueError, match="token_file"):
        HttpStatusSettings(enabled=True, host="192.168.0.5")
    assert HttpStatusSettings(enabled=True, host="::1").loopback_only()
    assert make_config().diagnostics.http.host == "127.0.0.1"
