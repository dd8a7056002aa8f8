"""Suite-wide test settings: how the tiers share the two cores under pytest-xdist.

The real-time flights (``tests/hil/test_fly_*.py``: MAVSDK against the plant, each flight a plant
process at 1 kHz plus MAVSDK's threads) run one at a time, all in one xdist group
(``--dist loadgroup``): two flights at once on a 2-core machine starve each other's plant and
MAVSDK and trip the service's stale-telemetry failsafe (0.2 s), as a loaded machine does. Every
other test is spread over both workers beside them. A flight test that fails after the machine
stood its plant or MAVSDK still is flown again, up to three times while every failed flight
stalled (tests/hil/stall.py says how that is told). The fidelity tests share one worker (their
one `companion fidelity` run).
"""
import pytest


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.nodeid.startswith("tests/hil/test_plant_fidelity.py"):
            # one worker for the module: its module-scoped fixture (`companion fidelity`, minutes
            # of CPU) ran once on each worker when its tests were spread over both, and under
            # load the two runs beside each other outlasted their timeout
            item.add_marker(pytest.mark.xdist_group("fidelity"))
        if item.nodeid.startswith("tests/hil/test_fly_"):
            item.add_marker(pytest.mark.xdist_group("flights"))
            if not item.nodeid.startswith("tests/hil/test_fly_faults.py"):   # (it has its own rule)
                from tests.hil.stall import again_after_a_stall
                item.obj = again_after_a_stall(item.obj)
                # room for the retries (tests/hil/stall.py: only after a stalled failed flight)
                from tests.hil.stall import RETRIES
                mark = item.get_closest_marker("timeout")
                limit = mark.args[0] if mark is not None and mark.args else config.getini("timeout")
                item.add_marker(pytest.mark.timeout((1 + RETRIES) * float(limit or 300)),
                                append=False)
