"""The controller exports of the correction table, each read back by a reader written here from the vendor's syntax
(not by the writer's code): numbers to the controller's resolution, signs, axis assignment, the sign convention
(applying the read-back table flattens the yaw), resampling of irregular targets, bad input, the command, and the
calibration run's ``export_formats``."""

from __future__ import annotations

import csv
import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest
from test_bag_sweep_calibration import P1 as SWEEP_P1
from test_bag_sweep_calibration import sweep_streams
from test_calibration_run import feed
from test_pivot_calibration import PARAMS

from flexgantry_ros.cli.export_table import main as export_main
from flexgantry_ros.core.calibration.exports import (
    FORMATS,
    DirectedTable,
    Direction,
    ExportOptions,
    Provenance,
    export_table,
)
from flexgantry_ros.core.calibration.params import CalibrationParams
from flexgantry_ros.core.calibration.run import CalibrationRun
from flexgantry_ros.core.errors import ConfigurationError
from flexgantry_ros.core.machine.correction import (
    CorrectionTable,
    DirectionalCorrection,
    build_correction_table,
    read_correction_csv,
    write_correction_csv,
    write_correction_yaml,
)

P1 = 1.397  # rad/m (Table 2, 1a)
RES = 1e-7  # m, the default increment
TARGETS = np.linspace(-0.32, 0.32, 33)


def yaw_curve(x: np.ndarray) -> np.ndarray:
    """A guideway-like yaw, rad: a few microradians of waviness."""
    return 4e-6 * np.sin(9.0 * x) + 1.5e-6 * np.cos(23.0 * x) + 2e-6 * x


def table_on(targets: np.ndarray) -> CorrectionTable:
    return build_correction_table(targets, yaw_curve(targets), P1)


# -- readers written from the vendors' documented syntax -----------------------------------------------------------
def read_twincat_st(text: str) -> dict[str, dict[str, object]]:
    """``aCompensation<axis>_<Dir> : ARRAY[1..N] OF ST_PositionCompensationTableElement := [(Position := p,
    Compensation := c), ...];`` and ``stCompensationParameter<axis>_<Dir> : ST_PositionCompensationTableParameter :=
    (MinPosition := ..., ...);`` -> per variable suffix: positions, values (axis unit), parameters."""
    out: dict[str, dict[str, object]] = {}
    for name, n, body in re.findall(
            r"aCompensation(\w+) : ARRAY\[1\.\.(\d+)\] OF ST_PositionCompensationTableElement := \[(.*?)\];", text,
            re.S):
        pairs = re.findall(r"\(Position := (-?[\d.]+), Compensation := (-?[\d.]+)\)", body)
        assert len(pairs) == int(n)
        out[name] = {"positions": np.array([float(p) for p, _ in pairs]),
                     "values": np.array([float(c) for _, c in pairs])}
    for name, body in re.findall(r"stCompensationParameter(\w+) : ST_PositionCompensationTableParameter := "
                                 r"\((.*?)\);", text):
        out[name]["parameter"] = dict(re.findall(r"(\w+) := ([^,]+)", body))
    assert text.count("VAR_GLOBAL") == 1 and text.rstrip().endswith("END_VAR")
    return out


def read_twincat_csv(text: str) -> tuple[np.ndarray, np.ndarray]:
    rows = list(csv.reader(line for line in text.splitlines() if not line.startswith("#")))
    assert rows[0] == ["Position", "Compensation"]
    values = np.array([[float(v) for v in row] for row in rows[1:]])
    return values[:, 0], values[:, 1]


def read_cec(text: str) -> dict[int, dict[str, object]]:
    """``%_N_NC_CEC_INI``, ``CHANDATA(1)``, ``$AN_CEC[t,N]=v``, ``$AN_CEC_<KEY>[t]=v``, ``M17``; ``;`` comments."""
    lines = [line.split(";")[0].strip() for line in text.splitlines()]
    lines = [line for line in lines if line]
    assert lines[0] == "%_N_NC_CEC_INI" and lines[1] == "CHANDATA(1)" and lines[-1] == "M17"
    tables: dict[int, dict[str, object]] = {}
    for line in lines[2:-1]:
        point = re.fullmatch(r"\$AN_CEC\[(\d+),(\d+)\]=(\S+)", line)
        key = re.fullmatch(r"\$AN_CEC_([A-Z_]+)\[(\d+)\]=(\S+)", line)
        if point:
            t, i, v = point.groups()
            values = tables.setdefault(int(t), {}).setdefault("values", {})
            assert isinstance(values, dict)
            values[int(i)] = float(v)
        else:
            assert key, line
            k, t, v = key.groups()
            tables.setdefault(int(t), {})[k] = v
    return tables


def cec_curve(entry: dict[str, object]) -> tuple[np.ndarray, np.ndarray]:
    """Positions (m) and values (m) of one CEC table from MIN, STEP, MAX and the points."""
    values = entry["values"]
    assert isinstance(values, dict)
    n = len(values)
    low, step, high = (float(str(entry[k])) for k in ("MIN", "STEP", "MAX"))
    assert high == pytest.approx(low + (n - 1) * step, abs=1e-9)
    return (low + step * np.arange(n)) * 1e-3, np.array([values[i] for i in range(n)]) * 1e-3


def read_isg(text: str) -> dict[str, str]:
    """``key value`` lines, ``#`` comments."""
    entries = {}
    for line in text.splitlines():
        if line.strip() and not line.startswith("#"):
            key, value = line.split()
            entries[key] = value
    return entries


def isg_curve(entries: dict[str, str], key: str) -> tuple[np.ndarray, np.ndarray]:
    """Positions (m) and corrections (m, the negated error the list holds, in 0.1 um) of one direction."""
    assert entries["kw.ssfk.unit"] == "1" and entries["kw.ssfk.bilateral"] == "1"
    n = int(entries["kw.ssfk.kw_nr_max"])
    start, interval = int(entries["kw.ssfk.kw_startpos"]), int(entries["kw.ssfk.interval"])
    errors = np.array([int(entries[f"kw.ssfk.table[{i}].{key}"]) for i in range(n)])
    return (start + interval * np.arange(n)) * 1e-7, -errors * 1e-7


def exported(tmp_path: Path, fmt: str, tables: list[DirectedTable], **options: object) -> list[Path]:
    report = export_table(tmp_path, "correction_table_1a", fmt, tables, ExportOptions(**options),  # type: ignore[arg-type]
                          Provenance("1a", "correction_table_1a_20261215T000000Z.csv"))
    return list(report.paths)


def curves(tmp_path: Path, fmt: str, tables: list[DirectedTable], **options: object
           ) -> dict[tuple[str, str], tuple[np.ndarray, np.ndarray]]:
    """(axis, direction) -> (positions m, corrections m), read back from the files."""
    paths = exported(tmp_path, fmt, tables, **options)
    out = {}
    if fmt == "twincat-nc":
        (path,) = paths
        for name, entry in read_twincat_st(path.read_text()).items():
            axis, direction = name.rsplit("_", 1)
            positions, values = entry["positions"], entry["values"]
            assert isinstance(positions, np.ndarray) and isinstance(values, np.ndarray)
            parameter = entry["parameter"]
            assert isinstance(parameter, dict)
            assert int(parameter["NoOfTableElements"]) == positions.size
            assert float(parameter["MinPosition"]) == positions[0] and float(parameter["MaxPosition"]) == positions[-1]
            assert parameter["Direction"] == f"WorkDirection{direction}" and parameter["Modulo"] == "FALSE"
            out[(axis, direction.lower())] = (positions * 1e-3, values * 1e-3)
    elif fmt == "twincat-nc-csv":
        for path in paths:
            axis, direction = re.fullmatch(r"correction_table_1a_twincat_nc_(\w+)_(both|positive|negative)_.*",
                                           path.stem).groups()  # type: ignore[union-attr]
            positions, values = read_twincat_csv(path.read_text())
            out[(axis, direction)] = (positions * 1e-3, values * 1e-3)
    elif fmt == "sinumerik-cec":
        (path,) = paths
        names = {"0": "both", "1": "positive", "-1": "negative"}
        for entry in read_cec(path.read_text()).values():
            assert entry["INPUT_AXIS"] == "(AX1)" and entry["MULT_BY_TABLE"] == "0" and entry["IS_MODULO"] == "0"
            out[(str(entry["OUTPUT_AXIS"]).strip("()"), names[str(entry["DIRECTION"])])] = cec_curve(entry)
    else:
        for path in paths:
            entries = read_isg(path.read_text())
            for key, direction in (("pos", "positive"), ("neg", "negative")):
                out[(entries["kopf.log_achs_name"], direction)] = isg_curve(entries, key)
    return out


# -- tests ---------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("fmt", FORMATS)
def test_each_export_reads_back_as_the_table_to_the_resolution_with_y1_on_the_y1_axis(fmt: str, tmp_path: Path
                                                                                       ) -> None:
    table = table_on(TARGETS)
    read = curves(tmp_path, fmt, [DirectedTable(table)])
    directions = ["positive", "negative"] if fmt == "isg" else ["both"]
    assert sorted(read) == sorted((axis, d) for axis in ("Y1", "Y2") for d in directions)
    for (axis, _), (positions, values) in read.items():
        np.testing.assert_allclose(positions, TARGETS, rtol=0, atol=RES / 2 + 1e-12)
        expected = table.y1 if axis == "Y1" else table.y2
        np.testing.assert_allclose(values, expected, rtol=0, atol=RES / 2 + 1e-12)
    # The sign convention: the read-back corrections, added to the setpoints, flatten the yaw (test_correction.py).
    direction = directions[0]
    y1, y2 = read[("Y1", direction)][1], read[("Y2", direction)][1]
    phi = yaw_curve(TARGETS)
    after = phi + P1 * (y1 - y2)
    assert np.ptp(after) < 0.05 * np.ptp(phi) and np.ptp(phi - P1 * (y1 - y2)) > 1.9 * np.ptp(phi)
    assert np.max(np.abs(after - phi.mean())) <= P1 * 2 * RES


@pytest.mark.parametrize("fmt", FORMATS)
def test_directional_tables_carry_their_direction(fmt: str, tmp_path: Path) -> None:
    positive, negative = table_on(TARGETS), build_correction_table(TARGETS, -yaw_curve(TARGETS), P1)
    read = curves(tmp_path, fmt, [DirectedTable(positive, Direction.POSITIVE),
                                  DirectedTable(negative, Direction.NEGATIVE)])
    assert sorted(read) == sorted((axis, d) for axis in ("Y1", "Y2") for d in ("positive", "negative"))
    for table, direction in ((positive, "positive"), (negative, "negative")):
        np.testing.assert_allclose(read[("Y1", direction)][1], table.y1, rtol=0, atol=RES / 2 + 1e-12)
        np.testing.assert_allclose(read[("Y2", direction)][1], table.y2, rtol=0, atol=RES / 2 + 1e-12)


@pytest.mark.parametrize("fmt", FORMATS)
def test_irregular_targets_are_resampled_equidistant_within_the_stated_difference(fmt: str, tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    targets = np.sort(TARGETS + rng.uniform(-0.004, 0.004, TARGETS.size))  # ISO 230-2: irregular intervals
    table = table_on(targets)
    report = export_table(tmp_path / "r", "t", fmt, [DirectedTable(table)])
    stated = re.search(r"largest difference from the measured table at its positions: (\S+) m",
                       report.paths[0].read_text())
    assert stated is not None and float(stated.group(1)) == report.max_difference
    read = curves(tmp_path, fmt, [DirectedTable(table)])
    for (axis, _), (positions, values) in read.items():
        steps = np.diff(positions)
        np.testing.assert_allclose(steps, steps[0], rtol=0, atol=1e-12)  # equidistant
        assert targets[0] <= positions[0] and positions[-1] <= targets[-1]
        expected = table.y1 if axis == "Y1" else table.y2
        assert np.max(np.abs(np.interp(targets, positions, values) - expected)) <= report.max_difference + 1e-15
    # Stated difference is small against the correction itself (the curve is reproduced, not only bounded).
    assert report.max_difference < 0.05 * np.ptp(table.y1)


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("case", ["too many points", "beyond the travel", "unknown axis", "empty axis", "same axis"])
def test_bad_input_is_refused_and_writes_no_file(fmt: str, case: str, tmp_path: Path) -> None:
    options: dict[str, object] = {
        "too many points": {"max_points": 20},
        "beyond the travel": {"travel": (-0.3, 0.3)},
        "unknown axis": {"axes": ("Y1", "1 Y")},
        "empty axis": {"axes": ("", "Y2")},
        "same axis": {"axes": ("Y1", "Y1")},
    }[case]
    with pytest.raises(ConfigurationError, match=f"export {fmt}: "):
        exported(tmp_path, fmt, [DirectedTable(table_on(TARGETS))], **options)
    assert list(tmp_path.iterdir()) == []


def test_a_nan_table_cannot_be_exported_and_default_limits_are_the_controllers() -> None:
    with pytest.raises(ConfigurationError, match="NaN"):
        CorrectionTable([0.0, 0.1], [np.nan, 0.0], [0.0, 0.0], P1)
    long = build_correction_table(np.linspace(-0.3, 0.3, 201), np.zeros(201), P1)
    with pytest.raises(ConfigurationError, match="at most 200"):
        export_table("/nonexistent_dir_never_created", "t", "sinumerik-cec", [DirectedTable(long)])
    assert not Path("/nonexistent_dir_never_created").exists()


def test_the_command_exports_a_calibration_table_and_refuses_bad_input_with_exit_2(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    table = table_on(TARGETS)
    source = write_correction_csv(tmp_path, "correction_table_1a", table)
    yaml_source = write_correction_yaml(tmp_path, "correction_table_1a", table)
    out = tmp_path / "out"
    assert export_main([str(source), "--format", "sinumerik-cec", "--out", str(out), "--y1-axis", "AX2",
                        "--y2-axis", "AX3"]) == 0
    (written,) = out.iterdir()
    text = written.read_text()
    assert "; configuration: 1a" in text and f"; source: {source}" in text and f"; p1: {P1!r} rad/m" in text
    tables = read_cec(text)
    assert [tables[t]["OUTPUT_AXIS"] for t in (0, 1)] == ["(AX2)", "(AX3)"]
    np.testing.assert_allclose(cec_curve(tables[0])[1], read_correction_csv(source).y1, atol=RES / 2 + 1e-12)
    capsys.readouterr()
    for bad in (["--max-points", "10"], ["--y1-axis", "y 1"]):
        assert export_main([str(source), "--format", "isg", "--out", str(out), *bad]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: export isg: ") and err.count("\n") == 1
    nan_file = tmp_path / "nan.csv"
    nan_file.write_text(source.read_text().replace(source.read_text().splitlines()[-1].split(",")[1], "nan", 1))
    assert export_main([str(nan_file), "--format", "twincat-nc", "--out", str(out)]) == 2
    assert "NaN" in capsys.readouterr().err
    assert export_main([str(tmp_path / "missing.csv"), "--format", "isg", "--out", str(out)]) == 2
    assert [p.name for p in out.iterdir()] == [written.name]
    assert export_main([str(yaml_source), "--format", "twincat-nc", "--out", str(tmp_path / "yaml")]) == 0
    (st,) = (tmp_path / "yaml").iterdir()
    np.testing.assert_allclose(read_twincat_st(st.read_text())["Y2_Both"]["values"], table.y2 * 1e3,  # type: ignore[arg-type]
                               atol=RES * 1e3 / 2 + 1e-12)


def test_the_command_exports_a_direction_dependent_correction_with_each_direction(tmp_path: Path) -> None:
    """A calibration's directional file: the ISG list's pos and neg columns are the positive and the negative table
    (bidirectional files give the same values in both), and the configuration comes from the file name."""
    correction = DirectionalCorrection(table_on(TARGETS), build_correction_table(TARGETS, -yaw_curve(TARGETS), P1))
    source = write_correction_yaml(tmp_path, "correction_table_1b_directional", correction)
    out = tmp_path / "out"
    assert export_main([str(source), "--format", "isg", "--out", str(out)]) == 0
    y1_list = next(p for p in out.iterdir() if "_isg_Y1_" in p.name)
    text = y1_list.read_text()
    assert "# configuration: 1b" in text
    entries = read_isg(text)
    for key, table in (("pos", correction.positive), ("neg", correction.negative)):
        np.testing.assert_allclose(isg_curve(entries, key)[1], table.y1, rtol=0, atol=RES / 2 + 1e-12)


def test_the_calibration_writes_the_asked_exports_beside_its_table(tmp_path: Path) -> None:
    params = dataclasses.replace(PARAMS, p1=SWEEP_P1, output_dir=str(tmp_path),
                                 export_formats=("sinumerik-cec", "isg"))
    run = CalibrationRun(params, write_files=True)
    (decision,) = [p.table for p in feed(run, sweep_streams()) if p.table is not None]
    assert decision.table is not None and decision.files_error is None
    csv_file, _, cec, *isg = decision.files
    assert cec.suffix == ".ini" and [p.suffix for p in isg] == [".lis", ".lis"]
    text = cec.read_text()
    assert f"; source: {csv_file}" in text and "; configuration: synthetic" in text
    np.testing.assert_allclose(cec_curve(read_cec(text)[0])[1], decision.table.y1, atol=RES / 2 + 1e-12)


def test_export_formats_are_checked() -> None:
    assert CalibrationParams().exports == ()
    with pytest.raises(ConfigurationError, match="export_formats"):
        CalibrationParams(export_formats=("sinumerik",))


def _alternating(amplitude: float) -> np.ndarray:
    return amplitude * np.where(np.arange(TARGETS.size) % 2 == 0, 1.0, -1.0)


@pytest.mark.fault("implausible")
@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("case", ["+-1e6 m", "+-3 mm beyond 1a's skew limit", "positions beyond the travel"])
def test_the_command_refuses_a_table_no_machine_may_get_in_every_format(
        fmt: str, case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 25: a +-1e6 m table was exported to every format, exit 0. The file's own header may state any travel;
    the bound is the skew limit of the configuration in the file's name (1a: 5.63 mm), the travel the axis's."""
    table = {
        "+-1e6 m": CorrectionTable(TARGETS, _alternating(1e6), -_alternating(1e6), P1),
        "+-3 mm beyond 1a's skew limit": CorrectionTable(TARGETS, _alternating(3e-3), -_alternating(3e-3), P1),
        "positions beyond the travel": CorrectionTable(TARGETS + 0.2, table_on(TARGETS).y1, table_on(TARGETS).y2, P1,
                                                       -1.0, 1.0),
    }[case]
    source = write_correction_csv(tmp_path, "correction_table_1a", table)
    out = tmp_path / "out"
    assert export_main([str(source), "--format", fmt, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"error: export {fmt}: correction table "), err
    expected = ("at row 24 is beyond the axis's travel: expected positions within [-0.35, 0.35] m"
                if case.startswith("positions") else "(the joints' skew limit)")
    assert expected in err, err
    assert not out.exists() or not any(out.iterdir())


@pytest.mark.fault("implausible")
def test_the_command_bounds_a_table_by_the_skew_limit_of_its_configuration(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """+-2 mm (|y1 - y2| 4 mm) is within 1a's skew limit (5.63 mm), beyond 2b's (1.82 mm) and the 1 mm bound of an
    unknown configuration."""
    source = write_correction_csv(tmp_path, "table", CorrectionTable(TARGETS, _alternating(2e-3),
                                                                       -_alternating(2e-3), P1))
    for configuration, code in (("1a", 0), ("2b", 2), ("", 2)):
        assert export_main([str(source), "--format", "isg", "--out", str(tmp_path / configuration),
                            "--configuration", configuration]) == code, capsys.readouterr().err


@pytest.mark.fault("files")
@pytest.mark.parametrize("fmt", FORMATS)
def test_the_command_refuses_a_configuration_label_of_several_lines(
        fmt: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 25: a label of three lines became three lines of a SINUMERIK program."""
    source = write_correction_csv(tmp_path, "correction_table_1a", table_on(TARGETS))
    out = tmp_path / "out"
    assert export_main([str(source), "--format", fmt, "--out", str(out), "--configuration", "1a\nG0 X100\nM30"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: export {fmt}: configuration label '1a\\nG0 X100\\nM30' is invalid: character 2 "
                          "('\\n') is not allowed") and err.count("\n") == 1, err
    assert not out.exists() or not any(out.iterdir())


@pytest.mark.fault("implausible")
def test_a_direction_dependent_correction_names_the_direction_beyond_the_bound(tmp_path: Path) -> None:
    good = table_on(TARGETS)
    huge = CorrectionTable(TARGETS, _alternating(1e-2), -_alternating(1e-2), P1)
    for fmt in FORMATS:
        with pytest.raises(ConfigurationError, match=f"^export {fmt}: the negative direction's correction table "
                                                     r"relative correction \|y1 - y2\| = 0.02 m at row 0"):
            exported(tmp_path, fmt, [DirectedTable(good, Direction.POSITIVE), DirectedTable(huge, Direction.NEGATIVE)])
    assert list(tmp_path.iterdir()) == []
