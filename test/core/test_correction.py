"""Tests of the correction table: sign convention, validation, interpolation, flat layout, files."""

import os

import numpy as np
import pytest
import yaml
from numpy.testing import assert_allclose, assert_array_equal

from flexgantry_ros.core.errors import ConfigurationError
from flexgantry_ros.core.machine.correction import (
    COLUMN_LABEL,
    DIRECTIONAL_COLUMN_LABEL,
    MAX_ROWS,
    ROW_LABEL,
    CorrectionTable,
    DirectionalCorrection,
    FlatDimension,
    apply_correction,
    apply_correction_rate,
    build_correction_table,
    correction_csv_text,
    correction_document,
    correction_from_flat,
    read_correction_csv,
    read_correction_yaml,
    write_correction_csv,
    write_correction_yaml,
)
from flexgantry_ros.core.machine.guideway import GuidewayModel, guideway_params

TARGETS = np.linspace(-0.32, 0.32, 33)
D_TRUE = 0.7158  # effective pivot distance of the emulated machine, m
P1 = 1.397  # identified slope, rad/m (Table 2, 1a)


def small_table(**changes: object) -> CorrectionTable:
    values: dict[str, object] = {
        "positions": [-0.1, 0.0, 0.2],
        "y1": [1e-6, -2e-6, 0.5e-6],
        "y2": [-1e-6, 2e-6, -0.5e-6],
        "p1": P1,
    }
    values.update(changes)
    return CorrectionTable(**values)  # type: ignore[arg-type]


def test_table_halves_the_relative_correction_with_opposite_signs_and_removes_the_mean() -> None:
    phi = np.array([3e-6, 5e-6, -2e-6])
    table = build_correction_table([-0.1, 0.0, 0.1], phi, P1)
    x_rel = -(phi - phi.mean()) / P1
    assert_allclose(table.y1, x_rel / 2, rtol=1e-15)
    assert_array_equal(table.y2, -table.y1)
    assert_allclose(np.sum(table.y1), 0.0, atol=1e-21)
    assert table.p1 == P1


@pytest.mark.parametrize("name", ["1a", "2b"])
def test_applying_the_table_flattens_the_guideway_yaw_and_the_opposite_sign_would_double_it(name: str) -> None:
    model = GuidewayModel(guideway_params(name), np.random.default_rng(8))
    table = build_correction_table(TARGETS, model.true_curve(TARGETS), P1)
    y = np.linspace(-0.32, 0.32, 1281)
    y1, y2 = apply_correction(table, y, y)
    corrected = (y1 - y2) / D_TRUE + model.yaw(y)
    flipped = (y2 - y1) / D_TRUE + model.yaw(y)
    before = np.ptp(model.yaw(y))
    # Left: interpolation between 20 mm nodes and the 0.3 % mismatch of p1 and 1 / D_TRUE.
    assert np.ptp(corrected) < 0.03 * before
    assert np.ptp(flipped) > 1.9 * before
    assert_allclose(0.5 * (y1 + y2), y, rtol=0, atol=1e-15)


def test_interpolation_is_linear_inside_and_clamped_outside() -> None:
    table = small_table()
    y1, y2 = table.interpolate([-0.3, -0.1, -0.05, 0.1, 0.2, 0.3])
    assert_allclose(y1, [1e-6, 1e-6, -0.5e-6, -0.75e-6, 0.5e-6, 0.5e-6], rtol=1e-12)
    assert_allclose(y2, -y1, rtol=1e-12)
    assert_allclose(table.x_rel_correction(0.1), -1.5e-6, rtol=1e-12)
    assert table.interpolate(np.zeros((2, 3)))[0].shape == (2, 3)


def test_corrected_setpoints_read_the_table_at_x_lin_and_rates_match_them() -> None:
    table = small_table()
    y1 = np.array([0.05, 0.0, -0.2])
    y2 = y1 - np.array([1e-4, 0.0, 2e-4])
    c1, c2 = table.interpolate(0.5 * (y1 + y2))
    assert_array_equal(apply_correction(table, y1, y2), (y1 + c1, y2 + c2))
    # Velocity: the derivative of the corrected position along a motion, by central differences.
    x = np.linspace(-0.15, 0.25, 401)[1:-1]
    v = 0.02
    h = 1e-7
    plus = apply_correction(table, x + v * h, x + v * h)
    minus = apply_correction(table, x - v * h, x - v * h)
    rates = apply_correction_rate(table, x, x, np.full_like(x, v), np.full_like(x, v))
    away = np.min(np.abs(x[:, None] - table.positions), axis=1) > 1e-6
    for k in range(2):
        assert_allclose(rates[k][away], ((plus[k] - minus[k]) / (2 * h))[away], rtol=1e-6)


@pytest.mark.fault("files")
@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"positions": [0.0, -0.1, 0.2]}, "strictly increasing.*row 1"),
        ({"positions": [-0.1, 0.0, 0.0]}, "strictly increasing"),
        ({"y1": [1e-6, np.nan, 0.0]}, "y1 .*finite.*row 1"),
        ({"y2": [0.0, 0.0]}, "equal lengths"),
        ({"positions": [-0.1, 0.0, 0.4]}, "within the travel"),
        ({"positions": [0.0], "y1": [0.0], "y2": [0.0]}, "at least 2"),
        ({"p1": 0.0}, "p1"),
        ({"y1": [[0.0, 0.0, 0.0]]}, "1-D"),
    ],
)
def test_invalid_tables_say_what_is_wrong(changes: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigurationError, match=match):
        small_table(**changes)


def test_flat_layout_round_trip_and_checks() -> None:
    table = small_table()
    flat = table.to_flat()
    assert flat.dims == (FlatDimension(ROW_LABEL, 3, 9), FlatDimension(COLUMN_LABEL, 3, 3))
    assert COLUMN_LABEL == "position,y1_correction,y2_correction"
    assert flat.data[:3] == (-0.1, 1e-6, -1e-6) and flat.data_offset == 0
    assert all(isinstance(v, float) for v in flat.data)
    back = CorrectionTable.from_flat(flat.data, flat.dims, P1)
    for name in ("positions", "y1", "y2"):
        assert_array_equal(getattr(back, name), getattr(table, name))
    shifted = CorrectionTable.from_flat((99.0, *flat.data), flat.dims, P1, data_offset=1)
    assert_array_equal(shifted.y1, table.y1)
    with pytest.raises(ConfigurationError, match="layout dimension"):
        CorrectionTable.from_flat(flat.data, (flat.dims[0], FlatDimension("columns", 3, 3)), P1)
    with pytest.raises(ConfigurationError, match="data length"):
        CorrectionTable.from_flat(flat.data[:-1], flat.dims, P1)
    with pytest.raises(ConfigurationError, match="2 dimensions"):
        CorrectionTable.from_flat(flat.data, flat.dims[:1], P1)


def directional() -> DirectionalCorrection:
    return DirectionalCorrection(small_table(), small_table(y1=[2e-6, -1e-6, 0.0], y2=[-2e-6, 1e-6, 0.0]))


def test_a_direction_dependent_correction_travels_in_one_message_with_five_columns() -> None:
    correction = directional()
    flat = correction.to_flat()
    assert flat.dims == (FlatDimension(ROW_LABEL, 3, 15), FlatDimension(DIRECTIONAL_COLUMN_LABEL, 5, 5))
    assert DIRECTIONAL_COLUMN_LABEL == "position,y1_positive,y2_positive,y1_negative,y2_negative"
    assert flat.data[:5] == (-0.1, 1e-6, -1e-6, 2e-6, -2e-6)
    back = correction_from_flat(flat.data, flat.dims, P1)
    assert isinstance(back, DirectionalCorrection)
    for name in ("positions", "y1", "y2"):
        assert_array_equal(getattr(back.positive, name), getattr(correction.positive, name))
        assert_array_equal(getattr(back.negative, name), getattr(correction.negative, name))
    one = correction_from_flat(small_table().to_flat().data, small_table().to_flat().dims, P1)
    assert isinstance(one, CorrectionTable)
    with pytest.raises(ConfigurationError, match="data length"):
        correction_from_flat(flat.data[:-1], flat.dims, P1)
    with pytest.raises(ConfigurationError, match="layout dimension"):  # a five-column row under another label
        correction_from_flat(flat.data, (flat.dims[0], FlatDimension("columns", 5, 5)), P1)


def test_a_direction_dependent_correction_is_one_file_with_both_tables(tmp_path: os.PathLike[str]) -> None:
    correction = directional()
    for write, read in ((write_correction_yaml, read_correction_yaml), (write_correction_csv, read_correction_csv)):
        back = read(write(tmp_path, "t", correction))
        assert isinstance(back, DirectionalCorrection) and back.p1 == P1
        assert_array_equal(back.positive.y1, correction.positive.y1)
        assert_array_equal(back.negative.y2, correction.negative.y2)
    text = correction_csv_text(correction)
    assert "# direction_mode: directional\n" in text
    assert "\nposition,y1_positive,y2_positive,y1_negative,y2_negative\n" in text
    document = correction_document(correction)["correction_table"]
    assert document["direction_mode"] == "directional" and "y1_correction_m" not in document
    assert document["y2_negative_correction_m"] == [-2e-6, 1e-6, 0.0]


@pytest.mark.fault("files")
@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda text: text.replace("direction_mode: directional", "direction_mode: bidirectional"),
         "direction_mode = 'bidirectional' is invalid: expected 'directional' for the columns"),
        (lambda text: text.replace(",0,0\n", ",0\n"), "must hold 5 numbers"),
    ],
)
def test_a_directional_file_whose_header_or_rows_do_not_fit_is_refused(tmp_path: os.PathLike[str], edit,  # type: ignore[no-untyped-def]
                                                                       match: str) -> None:
    path = os.path.join(tmp_path, "table.csv")
    with open(path, "w", encoding="utf-8") as f:
        f.write(edit(correction_csv_text(directional())))
    with pytest.raises(ConfigurationError, match=match):
        read_correction_csv(path)


@pytest.mark.parametrize(
    "positions", [TARGETS, TARGETS + np.r_[0.0, np.linspace(1e-3, -1e-3, 31), 0.0]], ids=["uniform", "irregular"]
)
def test_files_round_trip_exactly_and_state_the_header(tmp_path: os.PathLike[str], positions: np.ndarray) -> None:
    phi = 1e-5 * np.sin(np.arange(33.0))
    table = build_correction_table(positions, phi, P1)
    for write, read in ((write_correction_yaml, read_correction_yaml), (write_correction_csv, read_correction_csv)):
        path = write(tmp_path, "angular correction 1a", table)
        assert path.name.startswith("angular_correction_1a_")
        back = read(path)
        for name in ("positions", "y1", "y2"):
            assert_array_equal(getattr(back, name), getattr(table, name))
        assert back.p1 == P1
    header = yaml.safe_load(next(tmp_path.glob("*.yaml")).read_text())["correction_table"]
    assert header["reference_axis"] == "x_lin" and header["direction_mode"] == "bidirectional"
    assert header["units"] == "m" and header["count"] == 33 and header["p1_rad_per_m"] == P1
    assert header["start_m"] == positions[0]
    if np.ptp(np.diff(positions)) > 1e-9:
        assert header["step_m"] is None
    else:
        assert header["step_m"] == pytest.approx(0.02, rel=1e-9)


def test_writers_never_overwrite(tmp_path: os.PathLike[str]) -> None:
    first, second = small_table(), small_table(y1=[0.0, 0.0, 0.0])
    paths = [write_correction_csv(tmp_path, "t", first), write_correction_csv(tmp_path, "t", second)]
    assert paths[0] != paths[1]
    assert_array_equal(read_correction_csv(paths[0]).y1, first.y1)
    assert_array_equal(read_correction_csv(paths[1]).y1, second.y1)
    assert sorted(p.name for p in paths) == sorted(os.listdir(tmp_path))


@pytest.mark.fault("files")
@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (
            lambda text: text.replace("direction_mode: bidirectional", "direction_mode: unidirectional"),
            "direction_mode",
        ),
        (lambda text: text.replace("# count: 3", "# count: 4"), "count = '4' does not match"),
        (lambda text: text.replace("# units: m\n", ""), "lacks \\['units'\\]"),
        (lambda text: text.replace("position,y1_correction", "y,y1_correction"), "column row"),
        (lambda text: text.replace("0.20000000000000001,", "0.2,x,"), "must hold 3 numbers"),
        (lambda text: text.replace("0.20000000000000001,", "0.5,"), "within the travel"),
    ],
)
def test_csv_reader_validates(tmp_path: os.PathLike[str], edit, match: str) -> None:  # type: ignore[no-untyped-def]
    text = correction_csv_text(small_table())
    path = os.path.join(tmp_path, "table.csv")
    with open(path, "w", encoding="utf-8") as f:
        f.write(edit(text))
    with pytest.raises(ConfigurationError, match=match):
        read_correction_csv(path)


@pytest.mark.fault("files")
def test_yaml_reader_validates(tmp_path: os.PathLike[str]) -> None:
    path = write_correction_yaml(tmp_path, "t", small_table())
    document = yaml.safe_load(path.read_text())
    document["correction_table"]["start_m"] = -0.2
    path.write_text(yaml.safe_dump(document))
    with pytest.raises(ConfigurationError, match="start_m = -0.2 does not match"):
        read_correction_yaml(path)
    del document["correction_table"]["y2_correction_m"]
    path.write_text(yaml.safe_dump(document))
    with pytest.raises(ConfigurationError, match="y2_correction_m"):
        read_correction_yaml(path)
    path.write_text("[1, 2]")
    with pytest.raises(ConfigurationError, match="correction_table"):
        read_correction_yaml(path)


# -- malformed files: one ConfigurationError naming the file, never another exception -------------------------------
def _yaml_text(**body_changes: object) -> str:
    document = correction_document(small_table())
    document["correction_table"].update(body_changes)
    return yaml.safe_dump(document)


MALFORMED = {
    "binary yaml": (".yaml", b"\x89PNG\r\n\x1a\n\x00\xff\xfe", "not a UTF-8 text file"),
    "latin-1 yaml": (".yaml", "correction_table:\n  units: \u00b5m\n".encode("latin-1"), "not a UTF-8 text file"),
    "binary csv": (".csv", b"\x00\x01\xff" * 20, "not a UTF-8 text file"),
    "latin-1 csv": (".csv", "# units: \u00b5m\n".encode("latin-1"), "not a UTF-8 text file"),
    "malformed yaml": (".yaml", b"correction_table: {units: [m\n", "not valid YAML"),
    "yaml column of text": (".yaml", _yaml_text(y1_correction_m=["a", "b", "c"]).encode(), "column y1"),
    "yaml column of lists": (".yaml", _yaml_text(positions_m=[[1], [2], [3]]).encode(), "column positions"),
    "yaml column of bools": (".yaml", _yaml_text(y2_correction_m=[True, False, True]).encode(), "column y2"),
    "yaml count not a number": (".yaml", _yaml_text(count="three").encode(), "count = 'three' is invalid"),
    "yaml start not a number": (".yaml", _yaml_text(start_m=[0.1]).encode(), r"start_m = \[0.1\] is invalid"),
    "yaml header a list": (".yaml", b"correction_table: [1, 2]\n", "correction_table"),
    "csv count not a number": (".csv", correction_csv_text(small_table()).replace("# count: 3", "# count: x").encode(),
                               "count = 'x' is invalid"),
    "csv step not a number": (".csv", correction_csv_text(small_table()).replace("# step_m: ", "# step_m: 1e").encode(),
                              "step_m = '1e' is invalid"),
    "csv p1 not a number": (".csv", correction_csv_text(small_table()).replace("# p1_rad_per_m: 1.397",
                                                                                "# p1_rad_per_m: fast").encode(),
                            "must be numbers"),
    # Two columns in three rows would reshape to two rows of three.
    "csv rows of two": (".csv", b"# units: m\nposition,y1_correction,y2_correction\n1,2\n3,4\n5,6\n",
                        "row 1 is \\['1', '2'\\]"),
}


@pytest.mark.fault("files")
@pytest.mark.parametrize("case", MALFORMED.values(), ids=MALFORMED.keys())
def test_malformed_file_is_one_configuration_error(tmp_path: os.PathLike[str], case: tuple[str, bytes, str]) -> None:
    suffix, data, match = case
    path = os.path.join(tmp_path, "table" + suffix)
    with open(path, "wb") as f:
        f.write(data)
    reader = read_correction_csv if suffix == ".csv" else read_correction_yaml
    with pytest.raises(ConfigurationError, match=match) as info:
        reader(path)
    assert str(info.value).startswith(path)


@pytest.mark.fault("files")
def test_table_of_too_many_rows_is_refused() -> None:
    n = MAX_ROWS + 1
    with pytest.raises(ConfigurationError, match=f"at most {MAX_ROWS} positions"):
        CorrectionTable(np.linspace(-0.3, 0.3, n), np.zeros(n), np.zeros(n))


