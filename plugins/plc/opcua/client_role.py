"""Client role: the PLC hosts the variables; the appliance subscribes to the Request and writes the Response.

One supervisor task owns the connection: connect, resolve the configured NodeIds
against the PLC's namespace array, read each node's DataType once, rewrite the
last response (a restarted PLC lost it), subscribe to the request variables, then
wait until the connection is lost and start over with exponential backoff.

Requests arrive through the subscription only (no polling). The notifications of
one publish are applied together and give one snapshot, so a PLC that writes the
block in one call is never seen half-written. Responses are written value only
(no status, no timestamps: S7-1500 refuses those) in each node's own data type,
in one Write call ordered so that ``status`` and ``result_seq`` come after the values
when they announce them (or, with ``split_response_write``, in separate calls).
"""

from __future__ import annotations

import asyncio
import logging
import math
from typing import Any
from urllib.parse import urlparse

from asyncua import Client, Node, ua
from asyncua.common.ua_utils import data_type_to_variant_type
from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256
from asyncua.crypto.uacrypto import CertProperties

from appliance.backoff import Backoff
from appliance.errors import ConfigError, OperationError, OperationTimeout
from appliance.plc.feed import RequestFeed
from appliance.plc.link import REQUEST_FIELDS, RESPONSE_FIELDS, RequestBlock, ResponseBlock
from appliance.plc.peer_faults import current_peer
from plugins.plc.opcua.address import (BLOCK_OF, FLOAT_FIELDS, from_value, parse_node_id, request_from_values,
                                       response_write_groups, same_block, to_variant)
from plugins.plc.opcua.options import Options
from plugins.plc.opcua.security import (MODES, TrustList, application_uri, key_format, private_key_bytes,
                                        read_password, trust_list)

_log = logging.getLogger(__name__)

PRODUCT_URI = "urn:carrier-appliance:product"
_PENDING_MAX = 256


class ConnectError(Exception):
    """One connection attempt failed; the message says why (logged once while it repeats)."""


def connect_url(endpoint: str) -> str:
    # A server endpoint listening on every interface is reached through loopback here.
    return endpoint.replace("://0.0.0.0", "://127.0.0.1", 1)


async def new_client(options: Options, *, name: str, trust: TrustList | None = None) -> Client:
    """An asyncua Client with security, login and trust list of ``options`` (not yet connected)."""
    timeout_s = options.io_timeout_ms / 1000
    client = Client(connect_url(options.effective_endpoint), timeout=timeout_s,
                    watchdog_intervall=options.watchdog_interval_ms / 1000)
    client.name = client.description = name
    client.application_uri = application_uri(options)
    client.product_uri = PRODUCT_URI
    client.session_timeout = options.session_timeout_ms
    if options.username is not None:
        client.set_user(options.username)
        client.set_password(read_password(options) or "")
    if options.security_mode != "None":
        client.certificate_validator = trust if trust is not None else trust_list(options, "server")
        key = private_key_bytes(options)
        assert key is not None  # the options pair certificate and key
        await asyncio.wait_for(client.set_security(
            SecurityPolicyBasic256Sha256, certificate=str(options.certificate),
            private_key=CertProperties(key, extension=key_format(key)), mode=MODES[options.security_mode]),
            timeout_s * 2)
    return client


async def close_client(client: Client, timeout_s: float) -> None:
    try:
        await asyncio.wait_for(client.disconnect(), timeout_s)
    except asyncio.CancelledError:
        client.disconnect_socket()
        raise
    except Exception:  # the PLC is gone already; drop the socket
        client.disconnect_socket()


def describe(exc: BaseException) -> str:
    if isinstance(exc, ua.UaStatusCodeError):
        return f"{type(exc).__name__} ({exc})"
    if isinstance(exc, (asyncio.TimeoutError, TimeoutError)):
        return "no answer in time"
    return f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__


class ClientRole:
    def __init__(self, options: Options) -> None:
        self.options = options
        self._specs = {name: parse_node_id(options.node_id_for(BLOCK_OF[name], name))
                       for name in REQUEST_FIELDS + RESPONSE_FIELDS}
        self._client: Client | None = None
        self._task: asyncio.Task[None] | None = None
        self._connected = False
        self._lost = asyncio.Event()
        self._attempted = asyncio.Event()
        self._up = asyncio.Event()
        self._fault: str | None = None
        self._fault_reasons: set[str] = set()  # the reasons this fault has logged
        self._closing = False
        self._trust: TrustList | None = None  # kept across attempts: a refusal is logged once
        self._lost_reason = ""
        self._by_node: dict[ua.NodeId, str] = {}
        self._response_nodes: dict[str, ua.NodeId] = {}
        self._response_types: dict[str, ua.VariantType] = {}
        self._request_types: dict[str, ua.VariantType] = {}
        self._values: dict[str, object] = {}
        self._bad: set[str] = set()
        self._batch: list[tuple[str, object, bool]] = []
        self._current = RequestBlock()
        self._feed = RequestFeed(_PENDING_MAX)
        self._written: ResponseBlock | None = None  # what the PLC holds, as far as we know
        self._wanted: ResponseBlock | None = None  # the newest block asked for
        self._write_lock = asyncio.Lock()
        self.connects = 0

    # -- lifecycle ------------------------------------------------------------------------------
    async def open(self) -> None:
        if self._task is not None:
            return
        read_password(self.options)  # a missing secret is a configuration error now, not a retry loop
        private_key_bytes(self.options)
        application_uri(self.options)
        self._task = asyncio.create_task(self._supervise(), name="opcua-client-supervisor")
        # Give the first attempt its chance so a reachable PLC is connected when open() returns;
        # an unreachable one is retried in the background.
        try:
            await asyncio.wait_for(self._attempted.wait(), self.options.io_timeout_ms / 1000 * 3)
        except asyncio.TimeoutError:
            pass

    async def close(self) -> None:
        task, self._task = self._task, None
        if task is None:
            return
        self._closing = True
        # asyncua swallows CancelledError in parts of its teardown, so one cancel may be
        # lost; the loop also stops at its next turn because of _closing.
        while not task.done():
            task.cancel()
            await asyncio.wait({task}, timeout=1.0)
        if not task.cancelled() and task.exception() is not None:
            _log.debug("OPC UA supervisor ended with %r", task.exception())
        self._closing = False

    @property
    def connected(self) -> bool:
        return self._connected

    async def wait_connected(self, timeout_s: float) -> bool:
        try:
            await asyncio.wait_for(self._up.wait(), timeout_s)
        except asyncio.TimeoutError:
            return False
        return True

    # -- supervisor -----------------------------------------------------------------------------
    async def _supervise(self) -> None:
        backoff = Backoff(self.options.reconnect_initial_ms / 1000, self.options.reconnect_max_ms / 1000)
        timeout_s = self.options.io_timeout_ms / 1000
        plc = urlparse(connect_url(self.options.effective_endpoint))
        current_peer.set((plc.hostname, plc.port or 4840))  # a refused PLC certificate names the PLC
        while not self._closing:
            client: Client | None = None
            try:
                self._lost.clear()
                if self._trust is None and self.options.trust_dir is not None:
                    self._trust = trust_list(self.options, "server")
                client = await new_client(self.options, name="carrier-appliance", trust=self._trust)
                client.connection_lost_callback = self._on_connection_lost
                await asyncio.wait_for(client.connect(), timeout_s * 2)
                await self._prepare(client)
                self._client = client
                self._connected = True
                self._up.set()
                self.connects += 1
                if self._fault is not None:
                    _log.warning("OPC UA: PLC at %s reachable again", client.server_url.geturl())
                else:
                    _log.info("OPC UA: connected to the PLC at %s", client.server_url.geturl())
                self._fault = None
                backoff.reset()
                self._attempted.set()
                await self._lost.wait()
                self._note_fault(f"connection lost ({self._lost_reason})")
            except asyncio.CancelledError:
                raise
            except ConfigError as exc:
                self._note_fault(str(exc))
            except Exception as exc:  # any failed attempt is retried; the reason is logged once
                self._note_fault(str(exc) if isinstance(exc, ConnectError) else describe(exc))
            finally:
                self._connected = False
                self._feed.lost()
                self._up.clear()
                self._client = None
                self._attempted.set()
                if client is not None:
                    await close_client(client, timeout_s)
            await backoff.sleep()

    def _note_fault(self, text: str) -> None:
        # Each reason once while the fault lasts: the first is often only "connection refused" (the PLC
        # still starting), and the one that keeps the link down (a node of the wrong type) comes after.
        if self._fault is None:
            self._fault_reasons = set()
            _log.warning("OPC UA: PLC at %s not usable: %s; retrying with backoff up to %.1f s",
                         connect_url(self.options.effective_endpoint), text, self.options.reconnect_max_ms / 1000)
        elif text not in self._fault_reasons:
            _log.warning("OPC UA: PLC at %s still not usable: %s", connect_url(self.options.effective_endpoint), text)
        self._fault_reasons.add(text)
        self._fault = text

    async def _on_connection_lost(self, exc: Exception) -> None:
        self._lost_reason = describe(exc)
        self._lost.set()

    def status_change_notification(self, status: ua.StatusChangeNotification) -> None:
        self._lost_reason = f"subscription status {status.Status}"
        self._lost.set()

    async def _prepare(self, client: Client) -> None:
        """Resolve NodeIds, read DataTypes, rewrite the response, read and subscribe to the request."""
        timeout_s = self.options.io_timeout_ms / 1000
        namespaces = await asyncio.wait_for(client.get_namespace_array(), timeout_s)
        nodes: dict[str, ua.NodeId] = {}
        for name, spec in self._specs.items():
            try:
                nodes[name] = spec.resolve(namespaces)
            except LookupError as exc:
                raise ConnectError(f"{name}: {exc}") from None
        names = list(nodes)
        types = await asyncio.wait_for(client.uaclient.read_attributes([nodes[n] for n in names],
                                                                       ua.AttributeIds.DataType), timeout_s)
        vtypes: dict[str, ua.VariantType] = {}
        for name, dv in zip(names, types):
            if dv.StatusCode is not None and not dv.StatusCode.is_good():
                raise ConnectError(f"{name}: node {self._specs[name].text} is not readable on the PLC "
                                   f"({dv.StatusCode.name})")
            vtypes[name] = await self._variant_type(client, name, dv.Value.Value)
        self._by_node = {nodes[n]: n for n in REQUEST_FIELDS}
        self._response_nodes = {n: nodes[n] for n in RESPONSE_FIELDS}
        self._response_types = {n: vtypes[n] for n in RESPONSE_FIELDS}
        self._request_types = {n: vtypes[n] for n in REQUEST_FIELDS}
        self._written = None  # the PLC may have restarted: write the whole block again
        if self._wanted is not None:
            async with self._write_lock:
                try:
                    await self._write(client, self._wanted)
                except OperationError as exc:  # a configuration problem on the PLC; keep serving requests
                    _log.warning("%s", exc)
        values = await asyncio.wait_for(client.uaclient.read_attributes(
            [nodes[n] for n in REQUEST_FIELDS], ua.AttributeIds.Value), timeout_s)
        for name, dv in zip(REQUEST_FIELDS, values):
            self._accept(name, dv.Value.Value if dv.Value is not None else None,
                         dv.StatusCode is None or dv.StatusCode.is_good())
        self._snapshot(force=True)
        await self._subscribe(client, [nodes[n] for n in REQUEST_FIELDS])

    async def _variant_type(self, client: Client, name: str, datatype: ua.NodeId) -> ua.VariantType:
        if datatype.NamespaceIndex == 0 and isinstance(datatype.Identifier, int) and 1 <= datatype.Identifier <= 25:
            vtype = ua.VariantType(datatype.Identifier)
        else:
            vtype = await asyncio.wait_for(data_type_to_variant_type(client.get_node(datatype)),
                                           self.options.io_timeout_ms / 1000)
        numeric = vtype in (ua.VariantType.Float, ua.VariantType.Double) if name in FLOAT_FIELDS else vtype in (
            ua.VariantType.Byte, ua.VariantType.SByte, ua.VariantType.UInt16, ua.VariantType.Int16,
            ua.VariantType.UInt32, ua.VariantType.Int32, ua.VariantType.UInt64, ua.VariantType.Int64)
        if not numeric:
            want = "Float" if name in FLOAT_FIELDS else "UInt16"
            raise ConnectError(f"{name}: node {self._specs[name].text} has data type {vtype.name}, a {want} "
                               f"is needed")
        return vtype

    async def _subscribe(self, client: Client, nodes: list[ua.NodeId]) -> None:
        timeout_s = self.options.io_timeout_ms / 1000
        interval = self.options.publishing_interval_ms
        keepalive = max(1, math.ceil(self.options.keepalive_ms / max(interval, 1.0)))
        # The PLC drops a subscription that gets no publish request for lifetime cycles; allow a
        # busy appliance half a minute before that happens.
        lifetime = max(3 * keepalive, math.ceil(30000 / max(interval, 1.0)))
        params = ua.CreateSubscriptionParameters(
            RequestedPublishingInterval=interval, RequestedMaxKeepAliveCount=keepalive,
            RequestedLifetimeCount=lifetime, MaxNotificationsPerPublish=0, PublishingEnabled=True, Priority=0)
        subscription = await asyncio.wait_for(client.create_subscription(params, self), timeout_s)
        handles = await asyncio.wait_for(subscription.subscribe_data_change(
            [client.get_node(n) for n in nodes], queuesize=self.options.queue_size,
            sampling_interval=self.options.sampling_interval_ms), timeout_s)
        for name, handle in zip(REQUEST_FIELDS, handles):
            if isinstance(handle, ua.StatusCode):
                raise ConnectError(f"{name}: cannot subscribe to {self._specs[name].text} ({handle.name})")

    # -- requests -------------------------------------------------------------------------------
    def datachange_notification(self, node: Node, val: Any, data: Any) -> None:
        name = self._by_node.get(node.nodeid)
        if name is None:
            return
        dv = data.monitored_item.Value
        good = dv is None or dv.StatusCode is None or dv.StatusCode.is_good()
        if not self._batch:
            # asyncua delivers each notification of one publish in its own task, all queued at
            # once; a flush queued behind them sees the whole publish.
            asyncio.get_running_loop().call_soon(self._flush)
        self._batch.append((name, val, good))

    def _flush(self) -> None:
        batch, self._batch = self._batch, []
        # A queue may hold several values of one variable (quick PLC transitions): each
        # round of values becomes its own snapshot, in order.
        while batch:
            seen: set[str] = set()
            rest = []
            for name, value, good in batch:
                if name in seen:
                    rest.append((name, value, good))
                    continue
                seen.add(name)
                self._accept(name, value, good)
            self._snapshot()
            batch = rest

    def _accept(self, name: str, value: object, good: bool) -> None:
        try:
            if not good:
                raise ValueError("the PLC reports a bad status for it")
            self._values[name] = from_value(name, value, self._request_types.get(name))
        except ValueError as exc:
            if name not in self._bad:
                _log.warning("request variable %s is unusable (%s); requests get BAD_REQUEST until it is "
                             "written again", name, exc)
            self._bad.add(name)
            return
        if name in self._bad:
            _log.info("request variable %s is usable again", name)
            self._bad.discard(name)

    def _snapshot(self, force: bool = False) -> None:
        block = request_from_values(self._values, self._bad)
        if same_block(block, self._current) and not force:
            return
        self._current = block
        self._feed.push(block)

    async def next_request(self, timeout_s: float) -> RequestBlock | None:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + max(timeout_s, 0.0)
        if not self._connected:
            try:
                await asyncio.wait_for(self._up.wait(), max(timeout_s, 0.0))
            except asyncio.TimeoutError:
                return None
        block = await self._feed.next(max(deadline - loop.time(), 0.0))
        return block if self._connected else None

    # -- responses ------------------------------------------------------------------------------
    async def write_response(self, block: ResponseBlock) -> None:
        self._wanted = block
        client = self._client
        if client is None or not self._connected:
            raise OperationError("OPC UA: PLC not reachable; the response is written when it is back")
        async with self._write_lock:
            try:
                await self._write(client, block)
            except (OperationError, ValueError):
                raise
            except (asyncio.TimeoutError, TimeoutError) as exc:
                self._lost_reason = "response write timed out"
                self._lost.set()
                raise OperationTimeout("OPC UA: response write timed out") from exc
            except (OSError, ConnectionError, ua.UaError) as exc:
                self._lost_reason = describe(exc)
                self._lost.set()
                raise OperationError(f"OPC UA: response write failed: {describe(exc)}") from exc

    async def _write(self, client: Client, block: ResponseBlock) -> None:
        groups = [g for g in response_write_groups(self._written, block) if g]
        if not self.options.split_response_write:
            groups = [[name for group in groups for name in group]] if groups else []
        for names in groups:
            await self._write_values(client, block, names)
        self._written = block

    async def _write_values(self, client: Client, block: ResponseBlock, names: list[str]) -> None:
        try:
            dvs = [ua.DataValue(to_variant(n, getattr(block, n), self._response_types[n]), StatusCode=None)
                   for n in names]
        except (ValueError, TypeError) as exc:
            raise OperationError(f"OPC UA: response not written: {exc}") from exc
        results = await asyncio.wait_for(client.uaclient.write_attributes(
            [self._response_nodes[n] for n in names], dvs, ua.AttributeIds.Value), self.options.io_timeout_ms / 1000)
        refused = [f"{n} ({r.name})" for n, r in zip(names, results) if not r.is_good()]
        if refused:
            self._written = None  # unknown what the PLC holds now: the next write rewrites everything
            raise OperationError(f"OPC UA: the PLC refused the response write of {', '.join(refused)}")

