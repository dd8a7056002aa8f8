"""Parallel evaluation on Dask distributed: one code path for a local cluster and an existing one.

    with cluster.client(workers=2) as c:            # a local cluster of 2 processes on loopback
        ...
    with cluster.client(scheduler="tcp://host:8786") as c:   # a running dask scheduler
        ...

Either way the caller gets a ``distributed.Client`` and submits plain functions of plain data
(``companion.montecarlo.evaluate``): on an existing cluster every worker must be able to import
the same ``companion`` (install it on each machine, ``pip install .``). A local cluster runs one
single-threaded worker process per core (the simulator is pure Python: threads would share one
GIL), listening on 127.0.0.1 only, on ports chosen at run time (the scheduler's HTTP server
too).
"""
from __future__ import annotations

import contextlib
import logging
import os
from typing import Iterator


def default_workers() -> int:
    """One worker per core this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


@contextlib.contextmanager
def client(scheduler: str | None = None, workers: int | None = None,
           timeout_s: float = 30.0) -> Iterator["object"]:
    """A ``distributed.Client``: connected to ``scheduler`` (``tcp://HOST:PORT``) when given, else
    to a new local cluster of ``workers`` processes (default: one per core), closed on exit."""
    from distributed import Client, LocalCluster

    if scheduler:
        c = Client(scheduler, timeout=timeout_s)
        try:
            yield c
        finally:
            c.close()
        return
    n = workers if workers is not None else default_workers()
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                           scheduler_port=0, dashboard_address="127.0.0.1:0",
                           silence_logs=logging.CRITICAL)
    try:
        c = Client(cluster, timeout=timeout_s)
        try:
            yield c
        finally:
            c.close()
    finally:
        cluster.close()


def n_workers(c) -> int:
    """How many workers the client's scheduler has now."""
    return len(c.scheduler_info().get("workers", {}))
