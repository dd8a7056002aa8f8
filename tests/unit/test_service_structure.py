"""The flight service's structure rules, read from its source: one clock, modules of a readable size."""
import re
from pathlib import Path

SERVICE = Path(__file__).resolve().parents[2] / "companion" / "service"
DIRECT_TIME = re.compile(r"time\.monotonic\(|time\.perf_counter\(|loop\.time\(|\.time\(\)")


def test_only_the_clock_module_reads_the_time():
    # GIVEN every module of the service but the clock WHEN its code is read (comments and
    # docstrings aside) THEN none reads monotonic time, a performance counter or the loop's time
    offenders = []
    for path in sorted(SERVICE.glob("*.py")):
        if path.name == "clock.py":
            continue
        for n, line in enumerate(path.read_text().splitlines(), 1):
            code = line.split("#", 1)[0]
            if DIRECT_TIME.search(code) and "time.time()" not in code and "``" not in code:
                offenders.append(f"{path.name}:{n}: {line.strip()}")
    assert offenders == []



def test_no_service_module_is_over_500_lines():
    long = {p.name: n for p in SERVICE.glob("*.py") if (n := len(p.read_text().splitlines())) > 500}
    assert long == {}
