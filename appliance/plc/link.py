"""The contract every PLC protocol plugin fills in (Modbus TCP, OPC UA, ...).

A link moves two blocks of fields (docs/plc-interface.md) between the
PLC and the handshake state machine; it knows nothing about the handshake.

Two bases, after python-can's ``BusABC`` (required methods abstract, optional
capabilities as methods with a working default):

- :class:`PlcConnection`: what ``PlcExchange`` drives (open, close, read the
  request block, write the response block). Wrappers such as the diagnostics
  tap implement only this.
- :class:`PlcLink`: a protocol plugin, registered under a key
  (``appliance.registry``, kind ``plc``). Besides the connection it names its
  ``Options`` model and the PLC's end of the exchange, for ``plc-sim``,
  ``bench-plc``, ``registers`` and the loopback runs (appliance/plc/sim.py).
"""

from __future__ import annotations

import abc
import math
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, Self

import pydantic

from appliance.domain import DetectionRequest, DetectionResult

if TYPE_CHECKING:
    from appliance.plc.fields import RegisterRow
    from appliance.plc.plc_side import PlcSide

NAN = math.nan


class ControlBits:
    REQUEST = 1 << 0
    CONTINUOUS = 1 << 1


class StatusBits:
    READY = 1 << 0
    BUSY = 1 << 1
    DONE = 1 << 2
    VALID = 1 << 3
    FAULT = 1 << 4


@dataclass(frozen=True, slots=True)
class RequestBlock:
    """The fields the PLC writes, as last seen."""

    control: int = 0
    request_id: int = 0
    carrier_type: int = 0
    expected_depth: float = 0.0
    expected_offset: float = 0.0
    expected_yaw: float = 0.0
    plc_heartbeat: int = 0


@dataclass(frozen=True, slots=True)
class ResponseBlock:
    """The fields the appliance writes. Written as one unit: DONE never before the values."""

    status: int = 0
    response_id: int = 0
    result_code: int = 0
    heartbeat: int = 0
    depth: float = NAN
    offset: float = NAN
    yaw: float = NAN
    confidence: float = NAN
    result_seq: int = 0
    processing_ms: int = 0  # units of 0.1 ms
    frame_age_ms: int = 0


REQUEST_FIELDS = tuple(RequestBlock.__dataclass_fields__)
RESPONSE_FIELDS = tuple(ResponseBlock.__dataclass_fields__)

# A PLC that calls OPC UA ``Detect`` bypasses the variable handshake.
DetectHandler = Callable[[DetectionRequest], Awaitable[DetectionResult]]


class PlcConnection(abc.ABC):
    """One connection (client role) or endpoint (server role) to one PLC.

    ``open()``/``close()`` are async, ``close()`` is safe twice; a connection is an
    async context manager. Client roles reconnect by themselves (supervisor with
    exponential backoff); ``connected`` tells whether the PLC is reachable now.
    """

    def __init__(self, options: Any) -> None:
        self.options = options

    @abc.abstractmethod
    async def open(self) -> None: ...

    @abc.abstractmethod
    async def close(self) -> None: ...

    @property
    @abc.abstractmethod
    def connected(self) -> bool: ...

    @abc.abstractmethod
    async def next_request(self, timeout_s: float) -> RequestBlock | None:
        """The request block when it changed (or at the latest after ``timeout_s``:
        the current one); None while the PLC is unreachable."""

    @abc.abstractmethod
    async def write_response(self, block: ResponseBlock) -> None:
        """Write the whole response block so that the PLC can never see DONE or
        ``result_seq`` before the values they cover. Raises OperationError."""

    def set_detect_handler(self, handler: DetectHandler | None) -> None:
        """Protocols with a call interface (OPC UA ``Detect``) use this; others ignore it."""

    async def __aenter__(self) -> Self:
        await self.open()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()


ROLES = ("client", "server")


class PlcLink(PlcConnection):
    """A PLC protocol plugin: the appliance's end of the exchange, plus what the tools need of the protocol.

    Required (a plugin without them cannot be defined or instantiated):

    - ``Options``: the pydantic options model (frozen, extra=forbid) with a field
      ``role: Literal["client", "server"]``; the model the configuration section
      ``plc.options`` is validated with. Checked when the class is defined.
    - :meth:`plc_side` and :meth:`register_map`, abstract.

    Optional, each with a default a plugin overrides where it does not fit:
    :meth:`default_role`, :attr:`location_heading`, :meth:`loopback_options`,
    :meth:`bench_target_ms`, :attr:`address`.
    """

    key: ClassVar[str]
    Options: ClassVar[type[pydantic.BaseModel]]
    #: The column heading of ``RegisterRow.location`` in ``carrier-appliance registers``.
    location_heading: ClassVar[str] = "address/NodeId"

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if _is_concrete(cls):  # an abstract intermediate base may leave Options to its subclasses
            _require_options_model(cls)

    @classmethod
    @abc.abstractmethod
    def plc_side(cls, role: str, options: Any) -> PlcSide:
        """The PLC's end for an appliance in ``role`` with these options (appliance ``client``: the PLC
        side is a server at the options' address; appliance ``server``: a client of it). ``options``
        may be the model or a plain dict."""

    @classmethod
    @abc.abstractmethod
    def register_map(cls, options: Any) -> list[RegisterRow]:
        """The effective map (addresses or NodeIds), one row per field, for ``carrier-appliance registers``."""

    @classmethod
    def default_role(cls) -> str:
        """The appliance's role when the configuration names none: the ``Options`` default."""
        return cls.Options.model_fields["role"].default

    @classmethod
    def loopback_options(cls, port: int) -> dict[str, Any]:
        """Option keys that put both ends on 127.0.0.1:``port`` (bench-plc, demo, tests)."""
        return {"host": "127.0.0.1", "port": port}

    @classmethod
    def bench_target_ms(cls, options: Any) -> float | None:
        """The request-to-DONE p99 target over loopback that ``bench-plc`` checks; None: no target."""
        return None

    @property
    def role(self) -> str:
        """``client`` or ``server``: the appliance's role in this exchange."""
        return self.options.role

    @property
    def address(self) -> str:
        """Where the PLC exchange is, for messages; this default reads ``host`` and ``port`` of the options."""
        return f"{self.options.host}:{self.options.port}"


def _is_concrete(cls: type) -> bool:
    # ABCMeta computes __abstractmethods__ only after __init_subclass__ ran, so look at the attributes.
    return not any(getattr(getattr(cls, name, None), "__isabstractmethod__", False)
                   for name in _LINK_ABSTRACT_METHODS)


def _require_options_model(cls: type) -> None:
    model = getattr(cls, "Options", None)
    if not (isinstance(model, type) and issubclass(model, pydantic.BaseModel)):
        raise TypeError(f"PLC plugin {cls.__module__}.{cls.__qualname__} needs a class attribute Options, "
                        f"the pydantic model of its plc.options (appliance/plc/link.py), not {model!r}")
    if "role" not in model.model_fields:
        raise TypeError(f"PLC plugin {cls.__module__}.{cls.__qualname__}: its Options model "
                        f"{model.__name__} needs a field role (one of {', '.join(ROLES)})")


_LINK_ABSTRACT_METHODS = frozenset(PlcLink.__abstractmethods__)
