"""The virtual-time event loop: timers fire in order at their virtual times, and no real time passes."""
import asyncio
import time

from companion.service.clock import LoopClock, VirtualTimeLoop, run_virtual


def test_a_long_sleep_on_virtual_time_takes_no_real_time_and_moves_the_clock_exactly():
    clock = LoopClock()

    async def main():
        t0 = clock.now()
        await clock.sleep(3600.0)
        return clock.now() - t0

    wall0 = time.monotonic()
    elapsed = run_virtual(main(), start_s=100.0)
    assert elapsed == 3600.0
    assert time.monotonic() - wall0 < 5.0


def test_timers_fire_in_the_order_and_at_the_virtual_times_they_were_set_for():
    clock = LoopClock()
    seen = []

    async def tick(name, period, n):
        for _ in range(n):
            await clock.sleep(period)
            seen.append((round(clock.now(), 9), name))

    async def main():
        await asyncio.gather(tick("a", 0.01, 5), tick("b", 0.025, 2))

    run_virtual(main())
    times = [t for t, _ in seen]
    assert times == sorted(times)
    assert [t for t, n in seen if n == "a"] == [0.01, 0.02, 0.03, 0.04, 0.05]
    assert [t for t, n in seen if n == "b"] == [0.025, 0.05]


def test_wall_time_moves_with_the_virtual_clock():
    clock = LoopClock()

    async def main():
        w0 = clock.wall()
        await clock.sleep(10.0)
        return clock.wall() - w0

    assert abs(run_virtual(main()) - 10.0) < 1e-6


def test_a_virtual_loop_still_runs_ready_callbacks_and_io_from_threads():
    loop = VirtualTimeLoop()

    async def main():
        return await asyncio.get_running_loop().run_in_executor(None, lambda: 42)

    try:
        assert loop.run_until_complete(main()) == 42
    finally:
        loop.close()
