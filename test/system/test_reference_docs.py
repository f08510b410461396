"""The reference tables of doc/reference.md (nodes, topics, QoS, parameters, files) are the ones the code
generates."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest
import readme_tables as reference

from flexgantry_ros.core.machine.laser import LaserInterferometerParams
from flexgantry_ros.core.parameters import param, specs
from flexgantry_ros.nodes import laser_interferometer

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "doc" / "reference.md"
STALE = f"doc/reference.md's tables are out of date: run {reference.COMMAND}"


@pytest.fixture(scope="module")
def generated() -> str:
    return reference.generate(ROOT)


def test_readme_reference_section_matches_the_code(generated: str) -> None:
    assert reference.section_of(README.read_text(encoding="utf-8")) == generated.removesuffix("\n"), STALE


def test_a_parameter_added_to_a_node_makes_the_section_stale(generated: str, monkeypatch: pytest.MonkeyPatch) -> None:
    @dataclass(frozen=True)
    class Extended(LaserInterferometerParams):
        warmup_time: float = param(2.0, "readings discarded after start", "s", 0.0, 60.0)

    monkeypatch.setattr(laser_interferometer, "LaserInterferometerParams", Extended)
    monkeypatch.setattr(laser_interferometer, "PARAMETERS", specs(Extended))
    changed = reference.generate(ROOT)
    assert "| `warmup_time` | double | `2.0` | s | [0.0, 60.0] | yes | readings discarded after start |" in changed
    assert changed != generated


def test_write_replaces_only_the_marked_section(generated: str, tmp_path: Path,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    readme = tmp_path / "README.md"
    before, after = "# Title\n\ntext before\n\n", "\n\n## Next\ntext after\n"
    readme.write_text(f"{before}{reference.BEGIN_MARKER}\nold tables\n{reference.END_MARKER}{after}", encoding="utf-8")
    monkeypatch.setattr(reference, "generate", lambda root: generated)
    assert reference.main(["--write", str(readme), "--root", str(ROOT)]) == 0
    text = readme.read_text(encoding="utf-8")
    assert text == f"{before}{reference.BEGIN_MARKER}\n{generated}{reference.END_MARKER}{after}"
    assert reference.section_of(text) == generated.removesuffix("\n")


def test_documented_nodes_are_the_ones_the_experiment_runs() -> None:
    from flexgantry_ros.core.testbench import PARTICIPANTS

    on_sim_time = {f"{instance.namespace}/{reference.module_name(module)}"
                   for module, instance in reference.node_plan() if instance.sim_time}
    assert on_sim_time == set(PARTICIPANTS), (
        "reference.instances() no longer runs the nodes as flexgantry-experiment does (core/testbench.py)")
