"""The shipped ArduPilot scenario flies with the shipped companion settings, as the README's
`companion plant --scenario ardupilot` then `companion fly` does (issue 14's last criterion)."""
from pathlib import Path

import pytest
import yaml

from companion.service import cli_fly
from hil.scenario import load_scenario
from tests.hil.test_fly_support import events, fly_args, fly_in_process, settings_file, truth_modes

pytestmark = [pytest.mark.hil, pytest.mark.timeout(120)]

REPO = Path(__file__).resolve().parents[2]


def test_the_shipped_scenario_keeps_guid_timeout_within_the_shipped_limit():
    limit = yaml.safe_load((REPO / "configs" / "companion.yaml").read_text())["failsafe"][
        "ardupilot_guid_timeout_max_s"]
    sc = load_scenario("ardupilot")
    assert sc["autopilot"] == "ardupilot"
    assert sc["params"]["GUID_TIMEOUT"] <= limit


def test_companion_fly_flies_the_shipped_ardupilot_scenario_as_shipped(plant_factory, tmp_path):
    # GIVEN the shipped scenario, unchanged
    plant = plant_factory(scenario="ardupilot")
    pr = cli_fly.prepare(fly_args(settings_file(tmp_path), connect=plant.address,
                                  trajectory="hover", duration=4.0))
    # WHEN the service flies with the shipped settings
    result, flight, svc = fly_in_process(pr)
    plant.stop()
    # THEN it read GUID_TIMEOUT, flew in GUIDED and landed
    assert result.exit_code == 0, result.reason
    assert any(e["event"] == "param" and e["name"] == "GUID_TIMEOUT" for e in events(flight))
    modes = " ".join(m for _, m in truth_modes(plant.truth_csv)).upper()
    assert "GUIDED" in modes and "LAND" in modes
    assert "landed" in {e["event"] for e in events(flight)}
