"""Compliant-joint stiffness (flexgantry_ros.core.machine.joints) and its command line, against closed forms."""

from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from numpy.testing import assert_allclose

from flexgantry_ros.cli import joint_stiffness
from flexgantry_ros.core.errors import JointModelError
from flexgantry_ros.core.machine.joints import (
    CONFIGURATIONS,
    RAIL_DISTANCE,
    Joint,
    Link,
    beam_centre_stiffness,
    configuration_joints,
    elastic_centre,
    link_stress_per_twist,
    load_joint,
    max_joint_twist,
    max_x_rel,
    rotate_stiffness,
    rotation_matrix,
    transfer_stiffness,
)

REPO = Path(__file__).resolve().parents[2]
E, NU = 210e9, 0.3
G_SHEAR = E / (2 * (1 + NU))
KAPPA = 5 / 6
# Rounding of sums of terms up to 1e9 N/m: relative 1e-12 is far below any modelling error and far above eps.
RTOL = 1e-12


def hand_stiffness(thickness: float, width: float, length: float, shear: bool = True) -> tuple[float, float, float]:
    """k_x, k_y, k_gamma of a clamped-clamped rectangular beam at its centre, written out by hand."""
    area, inertia = width * thickness, width * thickness**3 / 12
    phi = 12 * E * inertia / (KAPPA * G_SHEAR * area * length**2) if shear else 0.0
    return E * area / length, 12 * E * inertia / ((1 + phi) * length**3), E * inertia / length


def sheet_phi(thickness: float, length: float) -> float:
    return 12 * E * (thickness**3 / 12) / (KAPPA * G_SHEAR * thickness * length**2)


def random_spd(rng: np.random.Generator) -> np.ndarray:
    a = rng.normal(size=(3, 3))
    return a @ a.T + 3 * np.eye(3)


# --- single beam -----------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("shear", [True, False])
@pytest.mark.parametrize(("thickness", "width", "length"), [(0.2e-3, 20e-3, 11.7e-3), (1.6e-3, 10e-3, 25e-3)])
def test_centre_stiffness_matches_hand_formulas(thickness: float, width: float, length: float, shear: bool) -> None:
    k = beam_centre_stiffness(thickness, width, length, E, NU, shear=shear)
    assert_allclose(k, np.diag(hand_stiffness(thickness, width, length, shear)), rtol=RTOL, atol=0)


def timoshenko_element(thickness: float, width: float, length: float) -> np.ndarray:
    """6x6 planar Timoshenko beam element, DOFs (u1, v1, th1, u2, v2, th2) (Przemieniecki)."""
    area, inertia = width * thickness, width * thickness**3 / 12
    phi = 12 * E * inertia / (KAPPA * G_SHEAR * area * length**2)
    c, ln = E * inertia / ((1 + phi) * length**3), length
    k = np.zeros((6, 6))
    k[np.ix_([0, 3], [0, 3])] = E * area / ln * np.array([[1, -1], [-1, 1]])
    k[np.ix_([1, 2, 4, 5], [1, 2, 4, 5])] = c * np.array(
        [
            [12, 6 * ln, -12, 6 * ln],
            [6 * ln, (4 + phi) * ln**2, -6 * ln, (2 - phi) * ln**2],
            [-12, -6 * ln, 12, -6 * ln],
            [6 * ln, (2 - phi) * ln**2, -6 * ln, (4 + phi) * ln**2],
        ]
    )
    return k


@pytest.mark.parametrize(("thickness", "length"), [(0.2e-3, 11.7e-3), (1.6e-3, 11.7e-3), (1.6e-3, 25e-3)])
def test_centre_stiffness_follows_from_the_timoshenko_element(thickness: float, length: float) -> None:
    width = 20e-3
    # Clamping node 1 leaves the node-2 block as the stiffness of the body end E = S + (L/2, 0).
    end = timoshenko_element(thickness, width, length)[3:, 3:]
    area, inertia = width * thickness, width * thickness**3 / 12
    cantilever_tip = length**3 / (3 * E * inertia) + length / (KAPPA * G_SHEAR * area)
    assert_allclose(np.linalg.inv(end)[1, 1], cantilever_tip, rtol=1e-10)
    centre = transfer_stiffness(end, (length / 2, 0.0), (0.0, 0.0))
    assert_allclose(centre, beam_centre_stiffness(thickness, width, length, E, NU), rtol=1e-10, atol=1e-6)


# --- transfer and rotation -------------------------------------------------------------------------------------------


def test_transfer_there_and_back_is_the_identity() -> None:
    rng = np.random.default_rng(4)
    k = random_spd(rng)
    a, b = rng.normal(scale=0.1, size=2), rng.normal(scale=0.1, size=2)
    assert_allclose(transfer_stiffness(transfer_stiffness(k, a, b), b, a), k, rtol=RTOL, atol=1e-12)
    assert_allclose(transfer_stiffness(k, a, a), k, rtol=0, atol=0)


def test_transfer_sign_convention_is_the_corrected_eq_10() -> None:
    kx, ky, kg = 3e8, 2e5, 40.0
    centre, dx, dy = np.array([0.01, 0.02]), 0.03, -0.004
    g = centre - (dx, dy)  # (dx, dy) = S - G: the offset points from the new point G to the old point S
    k_g = transfer_stiffness(np.diag([kx, ky, kg]), centre, g)
    expected = [[kx, 0, -dy * kx], [0, ky, dx * ky], [-dy * kx, dx * ky, dy**2 * kx + dx**2 * ky + kg]]
    assert_allclose(k_g, expected, rtol=RTOL)
    # A pure rotation gamma about G moves S by gamma * (-dy, dx); the spring forces at S, moved to G, are K_G u_G.
    gamma = 1e-4
    f_s = np.diag([kx, ky, kg]) @ (gamma * np.array([-dy, dx, 1.0]))
    moment_about_g = f_s[2] + dx * f_s[1] - dy * f_s[0]
    assert_allclose(k_g @ [0, 0, gamma], [f_s[0], f_s[1], moment_about_g], rtol=RTOL)


def test_transfer_of_a_rotated_matrix_equals_rotation_of_the_transferred_matrix() -> None:
    rng = np.random.default_rng(7)
    k_local, alpha = random_spd(rng), 0.7
    a_local, b_local = rng.normal(scale=0.05, size=2), rng.normal(scale=0.05, size=2)
    r2 = rotation_matrix(alpha)[:2, :2]
    k_rotated_first = transfer_stiffness(rotate_stiffness(k_local, alpha), r2 @ a_local, r2 @ b_local)
    k_transferred_first = rotate_stiffness(transfer_stiffness(k_local, a_local, b_local), alpha)
    assert_allclose(k_rotated_first, k_transferred_first, rtol=1e-10, atol=1e-10)


def test_rotation_is_r_k_rt_with_the_signs_of_eq_15() -> None:
    kx, ky, kyg, kg, alpha = 5e8, 1e5, 3e3, 200.0, 0.4
    c, s = math.cos(alpha), math.sin(alpha)
    local = np.array([[kx, 0, 0], [0, ky, kyg], [0, kyg, kg]])
    expected = [
        [c * c * kx + s * s * ky, s * c * (kx - ky), -s * kyg],
        [s * c * (kx - ky), s * s * kx + c * c * ky, c * kyg],
        [-s * kyg, c * kyg, kg],
    ]
    assert_allclose(rotate_stiffness(local, alpha), expected, rtol=RTOL)
    # A link along the global y axis resists u_y axially.
    assert_allclose(rotate_stiffness(np.diag([kx, ky, kg]), math.pi / 2)[1, 1], kx, rtol=RTOL)


@pytest.mark.parametrize("monolithic", [False, True])
@pytest.mark.parametrize("name", sorted(CONFIGURATIONS))
def test_joint_stiffness_is_symmetric_positive_definite(name: str, monolithic: bool) -> None:
    for joint in configuration_joints(name, monolithic=monolithic):
        for point in [(0.0, 0.0), tuple(joint.geometric_centre()), (0.3, -0.2)]:
            k = joint.stiffness(point)
            assert_allclose(k, k.T, rtol=RTOL, atol=0)
            assert np.linalg.eigvalsh(k).min() > 0


# --- package of sheets versus monolithic block ---------------------------------------------------------------------


def package_and_block(n: int, shear: bool) -> tuple[Link, Link]:
    link = Link(n_sheets=n, sheet_thickness=0.2e-3, free_length=11.7e-3, width=20e-3, shear=shear, name="P")
    return link, Link(**{**link.__dict__, "monolithic": True})


@pytest.mark.parametrize("shear", [True, False])
@pytest.mark.parametrize("n", [1, 2, 3, 8])
def test_package_keeps_axial_and_rotational_stiffness_of_the_block(n: int, shear: bool) -> None:
    package, block = package_and_block(n, shear)
    kp, km = np.diag(package.local_stiffness()), np.diag(block.local_stiffness())
    assert_allclose(kp[[0, 2]], km[[0, 2]], rtol=RTOL)
    assert_allclose(km, hand_stiffness(n * 0.2e-3, 20e-3, 11.7e-3, shear), rtol=RTOL)


@pytest.mark.parametrize("n", [1, 2, 3, 8])
def test_package_lower_right_block_is_reduced_by_n_squared_without_shear(n: int) -> None:
    package, block = package_and_block(n, shear=False)
    dx = 0.03
    k_sigma, k_m = package.stiffness((-dx, 0.0)), block.stiffness((-dx, 0.0))
    kx_m, ky_m, kg_m = np.diag(block.local_stiffness())
    # Eq. (12), (13) corrected: the coupling entries carry dx.
    assert_allclose(k_m[1:, 1:], [[ky_m, dx * ky_m], [dx * ky_m, dx**2 * ky_m + kg_m]], rtol=RTOL)
    ky_s = ky_m / n**2
    assert_allclose(k_sigma[1:, 1:], [[ky_s, dx * ky_s], [dx * ky_s, dx**2 * ky_s + kg_m]], rtol=RTOL)
    assert_allclose(k_sigma[0, 0], kx_m, rtol=RTOL)


@pytest.mark.parametrize("n", [2, 3, 8])
def test_package_bending_stiffness_with_shear_has_the_corrected_factor(n: int) -> None:
    package, block = package_and_block(n, shear=True)
    ky_m, ky_s = block.local_stiffness()[1, 1], package.local_stiffness()[1, 1]
    phi_e = sheet_phi(0.2e-3, 11.7e-3)
    assert_allclose(ky_s, ky_m / n**2 * (1 + n**2 * phi_e) / (1 + phi_e), rtol=RTOL)
    # The plain N^2 law of Eq. (13) is measurably wrong with shear: why the joints use it only without shear.
    assert abs(ky_s / (ky_m / n**2) - 1) > 1e-4


@pytest.mark.parametrize("shear", [True, False])
@pytest.mark.parametrize("n", [1, 2, 8])
def test_eq_11_in_sheet_terms_holds_with_and_without_shear(n: int, shear: bool) -> None:
    package, _ = package_and_block(n, shear)
    kx, ky, kg = hand_stiffness(0.2e-3, 20e-3, 11.7e-3, shear)
    dx = 0.025
    expected = [[n * kx, 0, 0], [0, n * ky, n * dx * ky], [0, n * dx * ky, n * dx**2 * ky + n**3 * kg]]
    assert_allclose(package.stiffness((-dx, 0.0)), expected, rtol=RTOL, atol=1e-9)


# --- joints: elastic and geometric centre ----------------------------------------------------------------------------


def sheet_link(centre: tuple[float, float], angle: float, name: str = "L", length: float = 11.7e-3) -> Link:
    return Link(n_sheets=8, sheet_thickness=0.2e-3, free_length=length, centre=centre, angle=angle, name=name)


def test_elastic_centre_does_not_depend_on_the_reference_point() -> None:
    joint = configuration_joints("2b")[0]
    centre = joint.elastic_centre()
    for point in [(0.1, 0.2), (-0.5, 0.03), tuple(joint.geometric_centre())]:
        assert_allclose(elastic_centre(joint.stiffness(point), point), centre, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", sorted(CONFIGURATIONS))
def test_translation_and_rotation_decouple_at_the_elastic_centre(name: str) -> None:
    joint = configuration_joints(name)[0]
    centre = joint.elastic_centre()
    k = joint.stiffness(centre)
    assert_allclose(k[:2, 2], 0.0, atol=1e-9 * np.abs(joint.stiffness()[:2, 2]).max())
    # There the rotational stiffness is the Schur complement, the least about any point.
    k0 = joint.stiffness()
    schur = k0[2, 2] - k0[:2, 2] @ np.linalg.solve(k0[:2, :2], k0[:2, 2])
    assert_allclose(joint.rotational_stiffness(centre), schur, rtol=1e-9)
    assert joint.rotational_stiffness(centre + np.array([1e-3, 0.0])) > joint.rotational_stiffness(centre)


def test_elastic_centre_of_symmetric_joints_is_known_by_construction() -> None:
    # Point symmetry about m: the couplings of the two links at m cancel.
    m = np.array([0.02, -0.01])
    offset = np.array([0.004, 0.015])
    pair = Joint((sheet_link(tuple(m + offset), 0.3, "a"), sheet_link(tuple(m - offset), 0.3, "b")))
    assert_allclose(pair.elastic_centre(), m, atol=1e-12)
    # Mirror symmetry about the line y = 0.01: the elastic centre lies on it.
    cross = Joint((sheet_link((0.0, 0.035), -0.5, "up"), sheet_link((0.0, -0.015), 0.5, "down")))
    assert_allclose(cross.elastic_centre()[1], 0.01, atol=1e-12)
    # Links crossing at their common centre: nothing couples there.
    x_joint = Joint((sheet_link((0.01, 0.02), 0.6, "c"), sheet_link((0.01, 0.02), -0.9, "d")))
    assert_allclose(x_joint.elastic_centre(), (0.01, 0.02), atol=1e-12)


def test_geometric_centre_of_two_crossing_links() -> None:
    pivot = np.array([-0.05, 0.02])
    first = sheet_link((0.0, 0.03), math.atan2(pivot[1] - 0.03, pivot[0]), "a")
    second = sheet_link((0.01, -0.04), math.atan2(pivot[1] + 0.04, pivot[0] - 0.01), "b")
    assert_allclose(Joint((first, second)).geometric_centre(), pivot, atol=1e-15)


@pytest.mark.parametrize("name", sorted(CONFIGURATIONS))
def test_configuration_pivots_match_table_1(name: str) -> None:
    config = CONFIGURATIONS[name]
    drive1, drive2 = configuration_joints(name)
    g1, g2 = drive1.geometric_centre(), drive2.geometric_centre()
    assert_allclose(g1, (-(RAIL_DISTANCE - config.pivot_distance) / 2, config.pivot_offset), atol=1e-15)
    # In the gantry frame the joints sit at X = +-rail/2: the pivots are d_G apart at Y = l_G.
    assert_allclose((g1[0] + RAIL_DISTANCE / 2) - (g2[0] - RAIL_DISTANCE / 2), config.pivot_distance, rtol=RTOL)
    assert_allclose(g2, (-g1[0], g1[1]), atol=1e-15)
    assert_allclose(drive1.rotational_stiffness(g1), drive2.rotational_stiffness(g2), rtol=1e-12)


@pytest.mark.parametrize("monolithic", [False, True])
@pytest.mark.parametrize("name", sorted(CONFIGURATIONS))
def test_rotational_stiffness_about_the_pivot_has_the_closed_form(name: str, monolithic: bool) -> None:
    # G lies on every link axis, so each link adds dx_i^2 k_y + k_gamma with dx_i = |S_i - G| (Eq. 11-13).
    joint = configuration_joints(name, monolithic=monolithic)[0]
    g = joint.geometric_centre()
    expected = 0.0
    for link in joint.links:
        _, ky_m, kg_m = hand_stiffness(8 * 0.2e-3, 20e-3, link.free_length)
        _, ky_e, _ = hand_stiffness(0.2e-3, 20e-3, link.free_length)
        ky = ky_m if monolithic else 8 * ky_e
        expected += float(np.sum((np.asarray(link.centre) - g) ** 2)) * ky + kg_m
    assert_allclose(joint.rotational_stiffness(g), expected, rtol=1e-12)


def test_packaging_lowers_the_rotational_stiffness_about_the_pivot() -> None:
    for name in CONFIGURATIONS:
        packaged, monolithic = configuration_joints(name)[0], configuration_joints(name, monolithic=True)[0]
        g = packaged.geometric_centre()
        assert packaged.rotational_stiffness(g) < 0.1 * monolithic.rotational_stiffness(g)
        assert monolithic == packaged.with_monolithic(True)


# --- errors -----------------------------------------------------------------------------------------------------------


def test_parallel_links_have_no_geometric_centre() -> None:
    joint = Joint((sheet_link((0.0, 0.0), 0.2, "left"), sheet_link((0.0, 0.05), 0.2 + math.pi, "right")))
    with pytest.raises(JointModelError, match=r"link 0 \('left'\) and link 1 \('right'\) are parallel"):
        joint.geometric_centre()
    with pytest.raises(JointModelError, match="at least two links"):
        Joint((sheet_link((0.0, 0.0), 0.2),)).geometric_centre()


def test_three_links_that_do_not_meet_in_one_point() -> None:
    links = (sheet_link((0, 0), 0.0, "a"), sheet_link((0, 0), 1.0, "b"), sheet_link((0, 0.01), 2.0, "c"))
    with pytest.raises(JointModelError, match="do not meet in one point"):
        Joint(links).geometric_centre()


@pytest.mark.fault("files")
@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("sheet_thickness", 0.0),
        ("free_length", -1e-3),
        ("width", 0.0),
        ("youngs_modulus", float("nan")),
        ("n_sheets", 0),
        ("n_sheets", 2.0),
        ("poisson_ratio", -1.0),
        ("centre", (0.0,)),
        ("angle", float("inf")),
    ],
)
def test_bad_link_dimensions_name_the_link_and_field(field: str, value: object) -> None:
    fields: dict[str, object] = {"n_sheets": 8, "sheet_thickness": 0.2e-3, "free_length": 11.7e-3, "name": "B2"}
    fields[field] = value
    with pytest.raises(JointModelError, match=rf"link 'B2': {field}"):
        Link(**fields)  # type: ignore[arg-type]


def test_singular_translational_block_is_an_error() -> None:
    with pytest.raises(JointModelError, match="singular"):
        elastic_centre(np.diag([1e6, 0.0, 1.0]), what="link 3 ('x')")
    with pytest.raises(JointModelError, match="needs at least one link"):
        Joint(())


def test_unknown_configuration_lists_the_valid_names() -> None:
    with pytest.raises(JointModelError, match=r"'3c'.*1a, 1b, 2a, 2b"):
        configuration_joints("3c")


# --- command line -----------------------------------------------------------------------------------------------------


def printed_matrix(text: str) -> np.ndarray:
    rows = [line.split()[1:] for line in text.splitlines() if line.strip().startswith(("f_x/N", "f_y/N", "M/(N*m)"))]
    return np.array(rows[:3], dtype=float)


@pytest.mark.parametrize("name", sorted(CONFIGURATIONS))
def test_cli_reports_each_configuration(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert joint_stiffness.main(["--config", name]) == 0
    out = capsys.readouterr().out
    joint = configuration_joints(name)[0]
    g = joint.geometric_centre()
    assert_allclose(printed_matrix(out), joint.stiffness(g), rtol=1e-6)
    assert f"{joint.rotational_stiffness(g):.6g} N*m/rad" in out
    for heading in ("elastic centre", "geometric centre", "package vs monolithic", "rotation about the pivot"):
        assert heading in out
    assert out.count("joint '") == 2


def test_cli_monolithic_and_point(capsys: pytest.CaptureFixture[str]) -> None:
    assert joint_stiffness.main(["--config", "1a", "--monolithic", "--point", "0.01", "-0.02"]) == 0
    out = capsys.readouterr().out
    joint = configuration_joints("1a", monolithic=True)[0]
    assert_allclose(printed_matrix(out), joint.stiffness((0.01, -0.02)), rtol=1e-6)
    assert "monolithic link(s)" in out


def joint_yaml(joint: Joint) -> dict[str, object]:
    return {
        "name": "from file",
        "links": [
            {
                "name": link.name,
                "n_sheets": link.n_sheets,
                "sheet_thickness": link.sheet_thickness,
                "free_length": link.free_length,
                "centre": list(link.centre),
                "angle": link.angle,
                "youngs_modulus": "210e9",
            }
            for link in joint.links
        ],
    }


def test_cli_reads_a_params_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    joint = configuration_joints("2a")[0]
    path = tmp_path / "joint.yaml"
    path.write_text(yaml.safe_dump(joint_yaml(joint)), encoding="utf-8")
    loaded, pivot = load_joint(path)
    assert loaded.links == joint.links and pivot is None
    assert joint_stiffness.main(["--params", str(path)]) == 0
    out = capsys.readouterr().out
    assert_allclose(printed_matrix(out), joint.stiffness(joint.geometric_centre()), rtol=1e-6)


def test_cli_reports_parallel_links_about_the_given_pivot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "parallelogram.yaml"
    link = "{n_sheets: 4, sheet_thickness: 1.0e-4, free_length: 0.02, centre: [0, %s]}"
    path.write_text(f"pivot: [0.0, 0.01]\nlinks:\n  - {link % 0.03}\n  - {link % -0.03}\n", encoding="utf-8")
    assert joint_stiffness.main(["--params", str(path)]) == 0
    out = capsys.readouterr().out
    joint, pivot = load_joint(path)
    assert pivot == (0.0, 0.01)
    assert "geometric centre: none" in out and "are parallel" in out
    assert f"{joint.rotational_stiffness(pivot):.6g} N*m/rad" in out
    assert_allclose(printed_matrix(out), joint.stiffness(pivot), rtol=1e-6)


@pytest.mark.fault("files")
@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("links: [\n", "while parsing"),
        ("- 1\n- 2\n", "expected a mapping"),
        ("links: []\n", "non-empty list"),
        ("links:\n  - {n_sheets: 8, free_length: 0.01}\n", "link 0: missing required key.*sheet_thickness"),
        (
            "links:\n  - {n_sheets: 8, sheet_thickness: 0.2e-3, free_length: 0.01}\n"
            "  - {n_sheets: 8, sheet_thickness: -0.2e-3, free_length: 0.01, name: B}\n",
            r"bad.yaml: link 1: link 'B': sheet_thickness = -0.0002 is invalid: expected a finite number > 0",
        ),
        ("links:\n  - {n_sheets: 8, sheet_thickness: 2.0e-4, free_length: 0.01, lenght: 1}\n", "unknown key.*lenght"),
        ("links:\n  - {n_sheets: 8, sheet_thickness: thin, free_length: 0.01}\n", "sheet_thickness must be a number"),
        ("links:\n  - {n_sheets: 0, sheet_thickness: 2.0e-4, free_length: 0.01}\n", "link 0: unnamed link: n_sheets"),
    ],
)
def test_cli_rejects_a_bad_file_cleanly(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], content: str, message: str
) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(content, encoding="utf-8")
    assert joint_stiffness.main(["--params", str(path)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.startswith("joint_stiffness: error:")
    assert re.search(message, captured.err), captured.err


def test_cli_as_a_module_exits_cleanly(tmp_path: Path) -> None:
    command = [sys.executable, "-m", "flexgantry_ros.cli.joint_stiffness"]
    ok = subprocess.run([*command, "--config", "2b"], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert ok.returncode == 0 and "elastic centre" in ok.stdout
    missing = tmp_path / "missing.yaml"
    bad = subprocess.run([*command, "--params", str(missing)], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2
    assert "missing.yaml" in bad.stderr and "Traceback" not in bad.stderr


# -- skew limit: hand-worked numbers for one link (E = 210 GPa, t = 0.2 mm, L = 10 mm, no shear) ---------------
def _sheet(**fields: object) -> Link:
    base = {"n_sheets": 1, "sheet_thickness": 0.2e-3, "free_length": 10e-3, "shear": False}
    return Link(**{**base, **fields})  # type: ignore[arg-type]


def test_twist_about_the_centre_of_one_sheet_is_pure_bending() -> None:
    # sigma / phi = E t / (2 L) = 210e9 * 0.2e-3 / (2 * 10e-3) = 2.1e9 Pa/rad
    assert link_stress_per_twist(_sheet(), (0.0, 0.0)) == pytest.approx(2.1e9, rel=1e-12)


def test_pivot_along_the_link_adds_the_s_bend() -> None:
    # G 30 mm behind S on the axis: v = 30 mm * phi across, end curvature 6 v / L^2 on top of phi / L:
    # E t / (2 L) * (1 + 6 * 30 / 10) = 2.1e9 * 19 = 3.99e10 Pa/rad
    assert link_stress_per_twist(_sheet(), (-30e-3, 0.0)) == pytest.approx(3.99e10, rel=1e-12)
    # The same with the link along y (angle 90 deg) and G 30 mm below it: the frame does not matter.
    assert link_stress_per_twist(_sheet(angle=math.pi / 2), (0.0, -30e-3)) == pytest.approx(3.99e10, rel=1e-12)


def test_pivot_across_the_link_stretches_it() -> None:
    # G 5 mm beside S: S moves 5 mm * phi along the link, strain phi * 5 mm / L:
    # E / L * (t/2 + 5 mm) = 2.1e13 * 5.1e-3 = 1.071e11 Pa/rad
    assert link_stress_per_twist(_sheet(), (0.0, -5e-3)) == pytest.approx(1.071e11, rel=1e-12)


def test_package_outer_sheet_and_monolithic_block() -> None:
    # 8 sheets: the outermost sits (8 - 1) * 0.1 mm = 0.7 mm off the axis: E / L * (0.1 mm + 0.7 mm) = 1.68e10;
    # the monolithic 1.6 mm block bends as one beam: E / L * 0.8 mm, the same at the centre.
    assert link_stress_per_twist(_sheet(n_sheets=8), (0.0, 0.0)) == pytest.approx(1.68e10, rel=1e-12)
    assert link_stress_per_twist(_sheet(n_sheets=8, monolithic=True), (0.0, 0.0)) == pytest.approx(1.68e10)
    # ... but 30 mm from the pivot the block's S-bend is eight times the sheet's: E/L * (0.8 mm * 19) vs
    # E/L * (0.1 mm * 19 + 0.7 mm).
    assert link_stress_per_twist(_sheet(n_sheets=8, monolithic=True), (-30e-3, 0.0)) == pytest.approx(3.192e11)
    assert link_stress_per_twist(_sheet(n_sheets=8), (-30e-3, 0.0)) == pytest.approx(5.46e10)


def test_max_twist_and_x_rel_of_a_joint_file(tmp_path: Path) -> None:
    # Two such sheets crossing at the pivot (0, 0): phi_max = 400 MPa / 2.1e9 Pa/rad = 0.190476 rad;
    # with d_G = 0.7 m, |x1 - x2| <= 0.133333 m.
    path = tmp_path / "cross.yaml"
    path.write_text(
        "pivot: [0.0, 0.0]\nlinks:\n"
        "  - {n_sheets: 1, sheet_thickness: 0.2e-3, free_length: 10.0e-3, angle: 0.7853981633974483, shear: false}\n"
        "  - {n_sheets: 1, sheet_thickness: 0.2e-3, free_length: 10.0e-3, angle: -0.7853981633974483, shear: false}\n",
        encoding="utf-8",
    )
    joint, _ = load_joint(path)
    assert max_joint_twist(joint, (0.0, 0.0), 400e6) == pytest.approx(400e6 / 2.1e9, rel=1e-12)
    assert max_x_rel(joint_file=path, pivot_distance=0.7, allowable_stress=400e6) == pytest.approx(
        0.7 * 400e6 / 2.1e9, rel=1e-12)
    with pytest.raises(JointModelError, match="needs the pivot distance"):
        max_x_rel(joint_file=path)


@pytest.mark.parametrize("name", ["1a", "1b", "2a", "2b"])
def test_paper_profile_is_within_the_skew_limit_of_the_sheet_packages(name: str) -> None:
    """The paper's step profile reaches x_rel 0.8 mm (Section 5.1) on all four configurations."""
    limit = max_x_rel(name)
    assert limit > 0.8e-3
    # Linear in the allowable stress; monolithic blocks of the same thickness allow less.
    assert max_x_rel(name, allowable_stress=200e6) == pytest.approx(limit / 2, rel=1e-12)
    assert max_x_rel(name, monolithic=True) < limit


@pytest.mark.fault("arguments")
def test_skew_limit_needs_joints() -> None:
    with pytest.raises(JointModelError, match="needs a configuration or a joint file"):
        max_x_rel()
    with pytest.raises(JointModelError, match="allowable_stress"):
        max_x_rel("1a", allowable_stress=0.0)
