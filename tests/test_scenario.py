"""Scenario loading: the shipped file loads; bad files fail with the field and file named."""

import subprocess
import sys
from pathlib import Path

import pytest

from bimanual.errors import ScenarioError
from bimanual.models import model_path
from bimanual.scenario import load_scenario, scenario_names

SHIPPED = model_path("workcell.scenarios.yaml")


def test_shipped_scenario_loads():
    scenario = load_scenario()
    assert scenario.arms == ["panda_left", "panda_right"]
    assert scenario.board.size_m == pytest.approx([0.60, 0.40, 0.02])
    assert scenario.board.mass_kg == pytest.approx(2.4)
    assert scenario.plant_config.time_step == pytest.approx(0.001)
    assert scenario.plant_config.discrete_contact_approximation == "sap"
    assert "Default" in scenario_names(SHIPPED)


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "bad.scenarios.yaml"
    path.write_text(text)
    return path


def _shipped_with(old: str, new: str) -> str:
    text = SHIPPED.read_text()
    assert old in text
    return text.replace(old, new, 1)


@pytest.mark.parametrize(
    "old, new, expected",
    [
        ("    mass_kg: 2.4\n", "    mas_kg: 2.4\n", "unknown field 'board.mas_kg'"),
        ("    mass_kg: 2.4\n", "", "missing field 'board.mass_kg'"),
        ("    gripper_kd: 40.0\n", "", "missing field 'controller.gripper_kd'"),
        ("  arms: [panda_left, panda_right]\n", "", "missing field 'arms'"),
        ("    mass_kg: 2.4\n", "    mass_kg: -1.0\n", "board.mass_kg"),
        ("    time_step: 0.001\n", "    time_stepp: 0.001\n", "time_stepp"),
    ],
)
def test_bad_field_is_named_with_file(tmp_path, old, new, expected):
    path = _write(tmp_path, _shipped_with(old, new))
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert expected in str(info.value)
    assert str(path) in str(info.value)


def test_missing_file_and_scenario(tmp_path):
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load_scenario(tmp_path / "nope.yaml")
    with pytest.raises(ScenarioError, match="no scenario named 'Other'"):
        load_scenario(SHIPPED, "Other")
    with pytest.raises(ScenarioError, match="not valid YAML"):
        load_scenario(_write(tmp_path, "Default: [unclosed\n"))


def test_cli_bad_scenario_exits_2(tmp_path):
    path = _write(tmp_path, _shipped_with("    mass_kg: 2.4\n", "    mas_kg: 2.4\n"))
    out = tmp_path / "view.html"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "bimanual.cli",
            "view",
            "--scenario-file",
            str(path),
            "--html",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert "board.mas_kg" in proc.stderr
    assert not out.exists()


def test_a_missing_model_or_directive_file_is_named(tmp_path, capsys):
    """Before: the scenario loaded, and building the station raised Drake's error."""
    from bimanual.cli import main

    missing = "package://bimanual/no_such.dmd.yaml"
    path = _write(tmp_path, _shipped_with("package://bimanual/workcell.dmd.yaml", missing))
    with pytest.raises(ScenarioError, match=r"directive #0 \(add_directives\).*no_such\.dmd\.yaml"):
        load_scenario(path)
    # A model file missing in a nested directive file.
    nested = tmp_path / "cell.dmd.yaml"
    nested.write_text(
        model_path("workcell.dmd.yaml").read_text().replace("table.sdf", "no_table.sdf")
    )
    path = _write(tmp_path, _shipped_with("package://bimanual/workcell.dmd.yaml",
                                          f"file://{nested}"))  # fmt: skip
    with pytest.raises(ScenarioError, match="no_table.sdf"):
        load_scenario(path)
    out = tmp_path / "view.html"
    assert main(["view", "--scenario-file", str(path), "--html", str(out)]) == 2
    err = capsys.readouterr().err
    assert "no_table.sdf" in err and err.count("\n") == 1 and not out.exists()


def test_an_alias_bomb_in_a_scenario_file_is_refused(tmp_path):
    lines = ["x0: &x0 [" + ", ".join(["lol"] * 10) + "]"]
    lines += [f"x{i}: &x{i} [" + ", ".join([f"*x{i - 1}"] * 10) + "]" for i in range(1, 9)]
    path = _write(tmp_path, SHIPPED.read_text() + "\n".join(lines) + "\n")
    with pytest.raises(ScenarioError, match="alias"):
        load_scenario(path)
