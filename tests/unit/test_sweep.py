"""companion compare --sweep FILE (companion/sweep.py): the Table 2 ratio over a set of vehicles
on a local Dask cluster; short runs."""
from __future__ import annotations

import json

import pytest

pytest.importorskip("distributed")

from companion import cli, config, sweep  # noqa: E402


def _file(tmp_path, text):
    p = tmp_path / "sweep.yaml"
    p.write_text(text, encoding="utf-8")
    return p


def test_a_sweep_file_lists_and_draws_vehicles(tmp_path):
    p = _file(tmp_path, "vehicles:\n  - paper\n  - {label: heavy, base: paper, mass_kg: 2.4}\n"
                        "distribution: {base: paper, n: 3, seed: 4}\n")
    vs, _ = sweep.load(p)
    assert [label for label, _ in vs][:2] == ["paper", "heavy"]
    assert vs[1][1]["mass_kg"] == 2.4 and vs[0][1]["mass_kg"] == 2.0
    assert len(vs) == 5
    # the draws are seeded: the same file gives the same vehicles
    assert sweep.load(p)[0] == vs
    assert len({v["mass_kg"] for _, v in vs[2:]}) == 3


@pytest.mark.parametrize("text, needle", [
    ("vehicles: []\n", "vehicles"),
    ("vehicles:\n  - {base: paper, mass: 3}\n", "vehicles[0].mass"),
    ("vehicles:\n  - {base: paper, mass_kg: -1}\n", "vehicles[0]"),
    ("cars: [paper]\n", "cars"),
    ("distribution: {base: paper, n: 0}\n", "distribution.n"),
])
def test_a_bad_sweep_file_is_a_usage_error_naming_the_key(tmp_path, capsys, text, needle):
    p = _file(tmp_path, text)
    assert cli.main(["compare", "--sweep", str(p), "--duration", "1"]) == 2
    err = capsys.readouterr().err
    assert str(p) in err and needle in err and "Traceback" not in err


def test_the_sweep_gives_each_vehicles_ratio_as_compare_does_and_draws_the_figure(tmp_path, capsys):
    p = _file(tmp_path, "vehicles:\n  - paper\n  - {label: light, base: paper, mass_kg: 1.6}\n")
    out = tmp_path / "out"
    # WHEN two vehicles are swept on a two-worker local cluster (2 s of the Table 2 scenario)
    assert cli.main(["compare", "--sweep", str(p), "--duration", "2", "--workers", "2",
                     "--out", str(out), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    rows = {r["vehicle"]: r for r in doc["rows"]}
    # THEN the paper row is what companion compare gives for the same scenario
    assert cli.main(["compare", "--duration", "2", "--json"]) == 0
    ref = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rows["paper"]["ratio"] == pytest.approx(ref["ratio_total"], rel=1e-9)
    assert rows["paper"]["iae"]["fopid"]["total"] == pytest.approx(
        ref["results"][0]["iae"]["total"], rel=1e-9)
    # AND the lighter vehicle flies differently
    assert rows["light"]["iae"]["fopid"]["total"] != rows["paper"]["iae"]["fopid"]["total"]
    assert doc["ratio"]["n"] == 2
    # AND the figure and the JSON are written
    assert (out / "sweep.png").stat().st_size > 1000
    assert json.loads((out / "sweep.json").read_text())["controllers"] == ["fopid", "fopid-splane"]
