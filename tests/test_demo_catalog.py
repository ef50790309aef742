"""`sard demo` offers only scenarios that plant someone to find, and lists them (issue 16 §5).

`hover`, `orbit` and `lawnmower` planted no person: `sard demo --scenario lawnmower` flew for
122 s and printed FAIL, and `--help` named no scenario. They are flight patterns for the fake
autopilot (the link and SITL tests fly them), so the demo refuses them at once, by name, and
`--help` lists the demos — one line each — and says what the others are for.
"""

from __future__ import annotations

import time

import pytest

from sard.cli.main import main
from sitl.catalog import SCENARIOS, bundled, demos
from sitl.scene import load_scene

FLIGHTS = {"hover", "orbit", "lawnmower"}


def _help(capsys: pytest.CaptureFixture[str]) -> str:
    with pytest.raises(SystemExit) as done:
        main(["demo", "--help"])
    assert done.value.code == 0
    return capsys.readouterr().out


def test_help_lists_each_demo_scenario_on_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    out = _help(capsys)
    listed = out.split("scenarios (--scenario NAME):\n", 1)[1].split("\n\n", 1)[0].splitlines()
    names = [line.split()[0] for line in listed]
    assert names == [e.name for e in demos()]
    assert {"demo", "launch", "thermal"} <= set(names) and not FLIGHTS & set(names)
    for line, e in zip(listed, demos(), strict=True):
        assert line.startswith("  ") and e.summary in line and len(e.summary) > 20
    assert "Not demos: hover, lawnmower, orbit plant no one" in out


@pytest.mark.parametrize("name", sorted(FLIGHTS))
def test_a_scenario_that_plants_no_one_is_refused_at_once(
    name: str, capsys: pytest.CaptureFixture[str]
) -> None:
    t0 = time.monotonic()
    assert main(["demo", "--scenario", name, "--deadline", "5", "--scale", "0.2"]) == 2
    assert time.monotonic() - t0 < 5  # before any model, autopilot or camera starts
    err = capsys.readouterr().err
    offered = ", ".join(e.name for e in demos())
    assert err == (
        f"sard: error: scenario {name}: plants no person to find (a flight pattern for the fake "
        f"autopilot): not a demo; demo scenarios: {offered}\n"
    )


def test_every_bundled_scenario_is_a_demo_that_plants_people_or_a_flight() -> None:
    """What the catalog counts is what the scene loader plants (the launch crew apart)."""
    entries = {e.name: e for e in bundled()}
    assert set(entries) == {p.stem for p in SCENARIOS.glob("*.toml")}
    for name, e in entries.items():
        spec = load_scene(SCENARIOS / f"{name}.toml")
        assert e.planted == sum(not p.crew for p in spec.persons), name
        assert (e.planted > 0) == (name not in FLIGHTS), name
        assert e.summary  # its `summary`, else its first comment line
        assert spec.scenario.summary in ("", e.summary)
