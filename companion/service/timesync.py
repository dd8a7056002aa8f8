"""The link's round trip measured with MAVLink TIMESYNC (the link's side of
:mod:`companion.core.link_delay`; no equation of the paper: this is the wire).

A link (:class:`companion.service.mavsdk_adapter.MavsdkLink`) sends a request (``tc1`` 0, ``ts1``
from :meth:`~companion.core.link_delay.RoundTrip.request`: the service's clock in ns, tagged)
every ``1 / rate_hz`` s from a task of its own (one queued send each: off the control step) and
hands every TIMESYNC of the autopilot to :func:`answers`' sink, stamped when it arrived. A
request (``tc1`` 0: ArduPilot broadcasts one every 10 s) is not an answer; an answer to anyone
else's request (MAVSDK's own) matches no ``ts1`` of ours: both are ignored.
"""
from __future__ import annotations

import asyncio
import json
from typing import Callable

from companion.core.link_delay import REQUEST_HZ
from companion.service.link import LinkError


def answers(estimator) -> Callable[[float, str], None]:
    """The sink for TIMESYNC messages ``(rx_time_s, fields JSON)``: answers to ``estimator``."""
    def sink(rx_s: float, text: str) -> None:
        try:
            f = json.loads(text)
            tc1, ts1 = int(f.get("tc1", 0)), int(f.get("ts1", 0))
        except (ValueError, TypeError, AttributeError):
            return
        if tc1 != 0:
            estimator.answer(ts1, rx_s)
    return sink


def start(send_message: Callable[[str, dict], None], clock, estimator, closed: Callable[[], bool],
          rate_hz: float = REQUEST_HZ) -> asyncio.Task:
    """The requests' task on the running loop, until ``closed()`` (or cancelled); a send that
    fails (``LinkError``, counted by the link) is skipped."""
    period = 1.0 / rate_hz

    async def requests() -> None:
        while not closed():
            try:
                send_message("TIMESYNC", {"tc1": 0, "ts1": estimator.request(clock.now())})
            except LinkError:
                pass
            await clock.sleep(period)

    return asyncio.get_running_loop().create_task(requests(), name="timesync")
