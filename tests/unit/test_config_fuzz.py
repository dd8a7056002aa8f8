"""Fuzzing every shipped YAML file (issue 12, item 3): a mutated file either loads or is refused
with a ConfigError of one line naming the file (the program's exit status 2); never a traceback.

Most examples run in-process through the loaders the programs call (``companion sim``'s
``cli.load_scenario``, the plant's ``load_scenario`` + ``Plant``, ``companion fly``'s settings);
a few run ``python -m companion sim`` on a mutated file and check exit status 2 and one line.
Mutations: of the parsed document (a key deleted, renamed or added, a value replaced by a hostile
one or perturbed, a value wrapped in a list) and of the text (bytes cut, inserted, lines
duplicated, invalid UTF-8). Seeded (derandomize), bounded (max_examples), no deadline; the
environment variable COMPANION_FUZZ_SCALE multiplies the number of examples (a deeper hunt by hand).
"""
from __future__ import annotations

import copy
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from companion import cli, config
from companion.config import CONFIG_DIR, ConfigError

REPO = Path(__file__).resolve().parents[2]
SHIPPED = sorted(p.relative_to(CONFIG_DIR) for p in CONFIG_DIR.rglob("*.yaml"))
SIM_KINDS = {"vehicles": "vehicle", "trajectories": "trajectory", "gains": "controller",
             "disturbances": "disturbance"}
SCALE = int(os.environ.get("COMPANION_FUZZ_SCALE", "1"))   # e.g. 30 for a deeper hunt by hand
FUZZ = settings(max_examples=8 * SCALE, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow])


def load_as_the_program_does(rel: Path, path: Path) -> None:
    """Load ``path`` (a mutated copy of ``configs/rel``) the way the program that reads it does."""
    folder = rel.parts[0] if len(rel.parts) > 1 else None
    if folder in SIM_KINDS:                               # companion sim / compare / tune
        files = {k: cli.DEFAULTS[k] for k in SIM_KINDS.values()}
        files[SIM_KINDS[folder]] = str(path)
        cli.load_scenario(**files)
    elif folder == "scenarios":                           # python -m hil --scenario PATH
        from hil.plant import Plant
        from hil.scenario import load_scenario

        Plant(load_scenario(str(path))).close()
    elif rel == Path("companion.yaml"):                   # companion fly --config PATH
        from companion.service import settings as service_settings

        service_settings.service_settings(service_settings.load(path), file=str(path),
                                          connect_url="udpin://127.0.0.1:0")
    else:  # pragma: no cover - test_config fails first for a file no loader reads
        raise AssertionError(f"configs/{rel}: no loader")


def outcome(rel: Path, path: Path) -> str:
    """``"loaded"`` or ``"refused"``; fails the test on anything but a one-line ConfigError."""
    try:
        load_as_the_program_does(rel, path)
    except ConfigError as e:
        text = str(e)
        assert "\n" not in text, repr(text)
        # the file itself, or (a scenario) a vehicle or disturbance file it names
        assert e.file == str(path) or rel.parts[0] == "scenarios", text
        return "refused"
    except cli.UsageError as e:                           # a rate that does not fit: status 2
        assert "\n" not in str(e), repr(str(e))
        return "refused"
    return "loaded"


# -- mutations of the parsed document ---------------------------------------------------------
SPECIALS = [None, True, False, 0, -1, -0.0, 5e-324, 1e-300, 1e308, 2 ** 63, 10 ** 400, -(10 ** 400),
            math.nan, math.inf, -math.inf, "", "1", ".inf", "nan", "x", "z410", "pid", "paper",
            "../../no/such.yaml", "a\nb", "\x00", [], {}, [1, 2], [1.0, 2.0, 3.0, 4.0], {"": None}]
_SCALARS = st.one_of(
    st.sampled_from(SPECIALS), st.none(), st.booleans(), st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(10 ** 400), max_value=10 ** 400), st.text(max_size=8),
)
HOSTILE = st.one_of(st.sampled_from(SPECIALS), st.recursive(_SCALARS, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=6), inner, max_size=3)),
    max_leaves=6)).map(copy.deepcopy)     # a copy: later mutations must not edit SPECIALS


def _paths(doc, here=()):
    """Every place in the document: mapping keys and list items, the document itself first."""
    yield here
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, here + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _paths(v, here + (i,))


def _perturb(v, factor):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return v
    try:
        return v * factor if math.isfinite(factor) else factor
    except OverflowError:                                 # an int beyond floats, times a float
        return factor


@st.composite
def mutated_document(draw, doc):
    doc = copy.deepcopy(doc)
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(list(_paths(doc))))
        op = draw(st.sampled_from(["replace", "delete", "add", "rename", "wrap", "perturb"]))
        if not path:                                       # the whole document
            doc = draw(HOSTILE) if op == "replace" else doc
            continue
        parent = doc
        for p in path[:-1]:
            parent = parent[p]
        last = path[-1]
        if op == "replace":
            parent[last] = draw(HOSTILE)
        elif op == "delete":
            del parent[last]
        elif op == "add" and isinstance(parent, dict):
            parent[draw(st.one_of(st.text(max_size=12), st.integers(), st.none()))] = draw(HOSTILE)
        elif op == "rename" and isinstance(parent, dict):
            parent[str(last) + draw(st.sampled_from(["_", "s", "_deg", " "]))] = parent.pop(last)
        elif op == "wrap":
            parent[last] = [parent[last]]
        elif op == "perturb":
            factor = draw(st.sampled_from([-1.0, 0.0, 1e-9, 0.5, 1.0001, 1e6, 1e300, math.inf,
                                           -math.inf, math.nan]))
            parent[last] = (_perturb(parent[last], factor) if not isinstance(parent[last], list)
                            else [_perturb(x, factor) for x in parent[last]])
        if not isinstance(doc, (dict, list)):
            break
    return doc


# -- mutations of the text --------------------------------------------------------------------
@st.composite
def mutated_bytes(draw, data: bytes):
    for _ in range(draw(st.integers(1, 3))):
        i = draw(st.integers(0, len(data)))
        j = draw(st.integers(i, min(len(data), i + 40)))
        op = draw(st.sampled_from(["cut", "insert", "replace", "duplicate", "truncate"]))
        junk = draw(st.one_of(
            st.sampled_from([b":", b": ", b"- ", b"\t", b"[", b"{", b"}", b"&a ", b"*a", b"!!set ",
                             b"!!python/object:os.system ", b"\xff\xfe", b"\x00", b"'", b'"',
                             b"\n  ", b"\n- x\n", b"<<: *a\n", b"%YAML 9\n", b"---\n", b"..."]),
            st.binary(max_size=6)))
        if op == "cut":
            data = data[:i] + data[j:]
        elif op == "insert":
            data = data[:i] + junk + data[i:]
        elif op == "replace":
            data = data[:i] + junk + data[j:]
        elif op == "duplicate":
            data = data[:j] + data[i:j] + data[j:]
        else:
            data = data[:i]
    return data


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz")


def _target(workdir: Path, rel: Path) -> Path:
    return workdir / ("-".join(rel.parts))


@pytest.mark.parametrize("rel", SHIPPED, ids=[str(p) for p in SHIPPED])
def test_a_mutated_document_loads_or_is_refused_in_one_line(rel, workdir):
    doc = yaml.safe_load((CONFIG_DIR / rel).read_text(encoding="utf-8"))
    path = _target(workdir, rel)

    @FUZZ
    @given(mutated_document(doc))
    def check(mutant):
        # GIVEN a shipped file with one to three mutations of its content
        path.write_text(yaml.safe_dump(mutant, allow_unicode=True, sort_keys=False), encoding="utf-8")
        # WHEN the program loads it  THEN it loads, or a one-line ConfigError names the file
        outcome(rel, path)

    check()


@pytest.mark.parametrize("rel", SHIPPED, ids=[str(p) for p in SHIPPED])
def test_a_mutated_text_loads_or_is_refused_in_one_line(rel, workdir):
    data = (CONFIG_DIR / rel).read_bytes()
    path = _target(workdir, rel)

    @settings(FUZZ, max_examples=5 * SCALE)
    @given(mutated_bytes(data))
    def check(mutant):
        # GIVEN a shipped file with bytes cut, inserted, replaced or duplicated
        path.write_bytes(mutant)
        # WHEN the program loads it  THEN it loads, or a one-line ConfigError names the file
        outcome(rel, path)

    check()


def test_the_mutations_reach_both_outcomes(workdir):
    # GIVEN the document mutations of a vehicle file  THEN some load and some are refused (a
    # fuzzer whose every mutant is refused at the top level would test nothing). Most mutants
    # are refused: 30 examples drew only refusals on some runs under xdist (the examples a
    # worker draws are not those of a single process), so 150 are drawn (about 1 s)
    rel = Path("vehicles") / "z410.yaml"
    doc = yaml.safe_load((CONFIG_DIR / rel).read_text(encoding="utf-8"))
    path = _target(workdir, rel)
    seen = set()

    @settings(FUZZ, max_examples=150 * SCALE)
    @given(mutated_document(doc))
    def check(mutant):
        path.write_text(yaml.safe_dump(mutant, allow_unicode=True, sort_keys=False), encoding="utf-8")
        seen.add(outcome(rel, path))

    check()
    assert seen == {"loaded", "refused"}


SIM_FILES = [p for p in SHIPPED if p.parts[0] in SIM_KINDS]


@settings(FUZZ, max_examples=3 * SCALE)
@given(st.data())
def test_companion_sim_on_a_mutated_file_exits_2_with_one_line(workdir, data):
    # GIVEN a mutation of a shipped vehicle, trajectory, gain or disturbance file that the
    # loaders refuse
    rel = data.draw(st.sampled_from(SIM_FILES))
    doc = yaml.safe_load((CONFIG_DIR / rel).read_text(encoding="utf-8"))
    path = workdir / f"sub-{'-'.join(rel.parts)}"
    path.write_text(yaml.safe_dump(data.draw(mutated_document(doc)), allow_unicode=True, sort_keys=False),
                    encoding="utf-8")
    assume(outcome(rel, path) == "refused")
    # WHEN `python -m companion sim` is given it
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    env.pop("COMPANION_CONFIG_DIR", None)
    proc = subprocess.run([sys.executable, "-m", "companion", "sim", "--duration", "0.05",
                           f"--{SIM_KINDS[rel.parts[0]]}", str(path)], cwd=REPO,
                          capture_output=True, text=True, timeout=120, env=env)
    # THEN it exits 2 with one line naming the file, and no traceback
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and str(path) in lines[0], proc.stderr
