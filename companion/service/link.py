"""What the flight service needs from a vehicle link, and the errors it may raise.

:class:`companion.service.mavsdk_adapter.MavsdkLink` implements it on MAVSDK 4; unit tests use
small fakes of the same shape. No equation of the paper: this is the I/O boundary.

Rules every implementation keeps:

- ``send_attitude_target`` is synchronous and only queues a send (microseconds): it is called from
  the control loop and must never wait on an executor or on a pending command;
- streams (:meth:`VehicleLink.stream`) yield ``(rx_time_s, fields)`` with ``rx_time_s`` on the
  ``time.monotonic()`` clock (the default asyncio loop's ``loop.time()``), stamped when the
  message arrived, not when the coroutine got round to it;
- ``connect`` returns once the link holds a HEARTBEAT of the vehicle, and a new
  ``stream("HEARTBEAT")`` starts with the latest one held (stamped when it arrived): a subscriber
  made after ``connect`` knows the vehicle's mode and armed state at once;
- commands are awaitable and never block the event loop.
"""
from __future__ import annotations

from typing import AsyncIterator, Protocol


class LinkError(RuntimeError):
    """The link could not do what was asked (no autopilot, a command denied or timed out)."""


class CommandDenied(LinkError):
    def __init__(self, what: str, result):
        super().__init__(f"{what}: {result}")
        self.what = what
        self.result = result


class VehicleLink(Protocol):
    autopilot: str          # "px4" | "ardupilot" | "other", known after connect()

    async def connect(self, url: str, timeout_s: float) -> None: ...
    def stream(self, message_name: str) -> AsyncIterator[tuple[float, dict]]: ...
    def send_attitude_target(self, fields: dict) -> None: ...
    def send_position_target(self, fields: dict) -> None: ...
    async def command_long(self, command: int, params: tuple[float, ...] = (),
                           timeout_s: float = 5.0) -> int: ...
    async def set_message_rate(self, message_id: int, rate_hz: float) -> int: ...
    async def get_param_float(self, name: str, timeout_s: float = 5.0) -> float: ...
    async def get_param_int(self, name: str, timeout_s: float = 5.0) -> int: ...
    async def arm(self) -> None: ...
    async def takeoff(self, altitude_m: float) -> None: ...
    async def land(self) -> None: ...
    async def hold(self) -> None: ...
    async def disarm(self) -> None: ...
    def close(self) -> None: ...
