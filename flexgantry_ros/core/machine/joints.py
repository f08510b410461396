"""Planar stiffness of compliant joints built from packaged flexible links (the paper's Section 3.2).

A joint connects a drive unit (ground) to the bridge plate (rigid body) through two or more flexible links. Each link
is a stack of thin spring-steel sheets clamped at both ends, modelled as a Timoshenko beam in the XY plane. All
matrices here are planar stiffness matrices ``K`` with ``f = K u``,

- displacement ``u = (u_x, u_y, gamma)`` in (m, m, rad) of a reference point of the rigid body,
- load ``f = (f_x, f_y, M)`` in (N, N, N*m) acting at that point,

so ``K[:2, :2]`` is in N/m, ``K[:2, 2]`` and ``K[2, :2]`` are in N/rad (= N*m/m) and ``K[2, 2]`` is in N*m/rad.
Every ``K`` is symmetric and positive definite, shape (3, 3) (or (..., 3, 3) where stated).

Some equations of the paper ("Compliant joints with remote centre of compliance for the improvement of the motion
accuracy of a gantry stage", Section 3.2) are wrong as printed (checked numerically, test/core/test_joints.py) and are
used corrected: the third row of the transfer matrix of Eq. (9) is (0, 0, 1) (as printed it mixes lengths into the
angle row; Eq. (11) follows only with (0, 0, 1)); the coupling entries of Eq. (12) are ``dx * k_y`` (units); Eq. (13)
holds exactly only without shear; the global stiffness of a rotated link is ``R K R^T`` (not ``R^T K R``, Eq. 15);
and at the link centre ``K_S = diag(EA/L, 12EI/((1+Phi)L^3), EI/L)``.

Conventions
-----------
Points are given in the joint frame, in metres, shape (2,). A link's angle ``alpha`` (rad) is the angle from the joint
frame's x axis to the link's axis (from its ground end to its body end; alpha and alpha + pi give the same stiffness).
Its local x axis runs along the link, its local y axis is normal to the sheets.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TypeAlias, TypeGuard

import numpy as np
import scipy.linalg
import yaml
from numpy.typing import ArrayLike, NDArray

from flexgantry_ros.core.errors import JointModelError, require
from flexgantry_ros.core.files import MAX_JOINT_FILE_BYTES, load_yaml_bounded
from flexgantry_ros.core.paper import TABLE1

FloatArray: TypeAlias = NDArray[np.float64]

SHEAR_COEFFICIENT_RECTANGLE = 5.0 / 6.0
"""Timoshenko shear coefficient kappa of a rectangular cross-section (-)."""

STEEL_YOUNGS_MODULUS = 210e9
"""Young's modulus of spring steel (Pa); the paper gives no material data."""

STEEL_POISSON_RATIO = 0.3
"""Poisson's ratio of spring steel (-)."""

DEFAULT_SHEET_WIDTH = 20e-3
"""Out-of-plane width of a sheet (m). Assumption: not given in the paper; it scales every stiffness linearly."""

DEFAULT_LINK_SPACING = 50e-3
"""Distance between the centres of the two links of a built-in joint (m). Assumption: not given in the paper."""

RAIL_DISTANCE = 0.770
"""Distance between the two guide rails (m), paper Section 4.1."""

# Largest accepted condition number of a translational block: beyond it the elastic centre is lost in rounding
# (a sound joint has about (L/t)^2 ~ 1e4..1e6, a single monolithic link less).
_MAX_TRANSLATIONAL_CONDITION = 1e12

# Two link axes are taken as parallel when the sine of the angle between them is below this; their intersection
# would then lie further away than 1e9 times the link spacing.
_PARALLEL_TOLERANCE = 1e-9

# Distance (m) by which the axes of more than two links may miss their common point: far above rounding of
# positions in the 0.1..1 m range, far below any machining tolerance.
_CONCURRENCY_TOLERANCE = 1e-9


def shear_parameter(
    thickness: float,
    free_length: float,
    youngs_modulus: float = STEEL_YOUNGS_MODULUS,
    poisson_ratio: float = STEEL_POISSON_RATIO,
) -> float:
    """Timoshenko shear parameter of a rectangular beam.

    ``Phi = 12 E I / (kappa G A L^2)`` with ``I = w h^3 / 12``, ``A = w h``, ``G = E / (2 (1 + nu))`` and
    ``kappa = 5/6``, which reduces to ``Phi = E h^2 / (kappa G L^2)``: the width cancels.

    Parameters
    ----------
    thickness : float
        In-plane thickness ``h`` of the beam (m).
    free_length : float
        Free (deforming) length ``L`` between the clamps (m).
    youngs_modulus : float
        ``E`` (Pa).
    poisson_ratio : float
        ``nu`` (-).

    Returns
    -------
    float
        ``Phi`` (-): the ratio of shear to bending compliance of a clamped-clamped beam.
    """
    shear_modulus = youngs_modulus / (2.0 * (1.0 + poisson_ratio))
    return youngs_modulus * thickness**2 / (SHEAR_COEFFICIENT_RECTANGLE * shear_modulus * free_length**2)


def beam_centre_stiffness(
    thickness: float,
    width: float,
    free_length: float,
    youngs_modulus: float = STEEL_YOUNGS_MODULUS,
    poisson_ratio: float = STEEL_POISSON_RATIO,
    *,
    shear: bool = True,
) -> FloatArray:
    r"""Stiffness of one clamped-clamped rectangular beam at its centre S, in its local axes.

    The beam runs from the ground (x = -L/2) to the rigid body (x = +L/2); S is the point of the rigid body at the
    centre of the undeformed beam (paper Fig. 3, Eq. 8 corrected)::

        K_S = diag(EA/L, 12 EI / ((1 + Phi) L^3), EI/L),   Phi = 12 EI / (kappa G A L^2)

    Derivation. The planar Timoshenko element with nodal DOFs (u1, v1, th1, u2, v2, th2) has the axial block
    ``EA/L [[1, -1], [-1, 1]]`` and the bending block, with ``c = EI / ((1 + Phi) L^3)``::

        c [[ 12,  6L,        -12,  6L       ],
           [ 6L,  (4+Phi)L², -6L,  (2-Phi)L²],
           [-12, -6L,         12, -6L       ],
           [ 6L,  (2-Phi)L², -6L,  (4+Phi)L²]]

    Node 1 is clamped, so the body end E keeps the node-2 block ``K_E = [[EA/L, 0, 0], [0, 12c, -6Lc],
    [0, -6Lc, (4+Phi)L²c]]`` (its compliance gives the cantilever's ``L^3/(3EI) + L/(kappa G A)``). A rigid rotation
    gamma about S moves E = S + (L/2, 0) by ``v_E = v_S + gamma L/2``, ``th_E = gamma``; with this
    (:func:`transfer_stiffness` from E to S) the strain energy ``u_E^T K_E u_E / 2`` becomes
    ``c [12 v^2 + 12 L v gamma + 3 L^2 gamma^2 - 12 L v gamma - 6 L^2 gamma^2 + (4+Phi) L^2 gamma^2] / 2
    = c [12 v^2 + (1+Phi) L^2 gamma^2] / 2``: the coupling vanishes at S, ``k_y = 12c`` and
    ``k_gamma = (1+Phi) L^2 c = EI/L`` (shear does not change the rotational stiffness at the centre).

    Parameters
    ----------
    thickness : float
        In-plane thickness ``h`` (m); ``A = w h``, ``I = w h^3 / 12``.
    width : float
        Out-of-plane width ``w`` (m).
    free_length : float
        Free length ``L`` (m).
    youngs_modulus : float
        ``E`` (Pa).
    poisson_ratio : float
        ``nu`` (-), for ``G = E / (2 (1 + nu))``.
    shear : bool
        False sets ``Phi = 0`` (Euler-Bernoulli beam, the limit G -> infinity).

    Returns
    -------
    numpy.ndarray
        ``K_S``, shape (3, 3), units as in the module docstring.
    """
    area = width * thickness
    second_moment = width * thickness**3 / 12.0
    phi = shear_parameter(thickness, free_length, youngs_modulus, poisson_ratio) if shear else 0.0
    bending = youngs_modulus * second_moment
    return np.diag(
        [
            youngs_modulus * area / free_length,
            12.0 * bending / ((1.0 + phi) * free_length**3),
            bending / free_length,
        ]
    )


def _floats(values: ArrayLike) -> FloatArray:
    """``values`` as a float64 array (no copy when it is one already)."""
    return np.asarray(values, dtype=np.float64)


def _rigid_transfer(offset: FloatArray) -> FloatArray:
    """Rigid-body map ``u_A = T u_B`` for ``offset = A - B`` (m), shape (..., 2) -> (..., 3, 3)."""
    t = np.zeros((*offset.shape[:-1], 3, 3))
    t[..., 0, 0] = t[..., 1, 1] = t[..., 2, 2] = 1.0
    t[..., 0, 2] = -offset[..., 1]
    t[..., 1, 2] = offset[..., 0]
    return t


def transfer_stiffness(stiffness: ArrayLike, from_point: ArrayLike, to_point: ArrayLike) -> FloatArray:
    """Express a stiffness matrix known at one point of a rigid body at another point of the same body.

    With ``d = from_point - to_point`` (the vector from the new point B to the old point A), a small motion
    ``u_B`` of the body moves A by ``u_A = T u_B`` with ``T = [[1, 0, -d_y], [0, 1, d_x], [0, 0, 1]]``, and a load
    at A is equivalent to ``f_B = T^T f_A`` (same force, moment about B). Hence ``K_B = T^T K_A T``. This is the
    paper's Eq. (9)/(10) with the corrected third row (0, 0, 1) and ``(dx, dy_i) = S_i - G``: the offset points from
    the new reference point G to the point S_i where the stiffness is known. Transferring back (swapping the points)
    uses ``T^-1`` and restores ``K_A`` exactly.

    Parameters
    ----------
    stiffness : array_like
        ``K_A``, shape (..., 3, 3).
    from_point : array_like
        Point A where ``stiffness`` applies (m), shape (..., 2).
    to_point : array_like
        Point B where the result applies (m), shape (..., 2).

    Returns
    -------
    numpy.ndarray
        ``K_B``, shape broadcast from the inputs, (..., 3, 3).
    """
    t = _rigid_transfer(_floats(from_point) - _floats(to_point))
    return _floats(np.swapaxes(t, -1, -2) @ _floats(stiffness) @ t)


def rotation_matrix(angle: float) -> FloatArray:
    """Planar ``R = [[c, -s, 0], [s, c, 0], [0, 0, 1]]`` (paper Eq. 14) mapping local components to global.

    Parameters
    ----------
    angle : float
        Angle ``alpha`` from the global x axis to the local x axis (rad).

    Returns
    -------
    numpy.ndarray
        ``R``, shape (3, 3), orthogonal: ``u_global = R u_local``, ``f_global = R f_local``.
    """
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotate_stiffness(stiffness: ArrayLike, angle: float) -> FloatArray:
    """Global components ``R K R^T`` of a stiffness given in local axes rotated by ``angle`` (same point).

    From ``f_l = K u_l``, ``u_l = R^T u_g`` and ``f_g = R f_l`` follows ``K_g = R K R^T`` (the printed ``R^T K R``
    of the paper's Eq. 15 is the inverse rotation; its expanded matrix has the s * k_y_gamma signs of ``R K R^T``).

    Parameters
    ----------
    stiffness : array_like
        Local stiffness, shape (3, 3).
    angle : float
        Angle from the global to the local x axis (rad).

    Returns
    -------
    numpy.ndarray
        Global stiffness at the same point, shape (3, 3).
    """
    r = rotation_matrix(angle)
    return _floats(r @ _floats(stiffness) @ r.T)


def elastic_centre(
    stiffness: ArrayLike, point: ArrayLike = (0.0, 0.0), *, what: str = "stiffness matrix"
) -> FloatArray:
    """Elastic centre: the point where translation and rotation decouple.

    Method. Write ``K`` at ``point`` O as ``[[A, b], [b^T, c]]`` (A the 2x2 translational block, b the coupling
    column). At P = O + p the coupling column of :func:`transfer_stiffness` is ``A t + b`` with
    ``t = J (O - P) = -J p``, ``J = [[0, -1], [1, 0]]``. It vanishes for ``J p = A^-1 b``, i.e. ``p = J^T A^-1 b =
    (q_2, -q_1)`` with ``q = A^-1 b``: one 2x2 linear solve. The result does not depend on O. At P the rotational
    stiffness is ``c - b^T A^-1 b``, the smallest rotational stiffness about any point.

    Parameters
    ----------
    stiffness : array_like
        ``K`` at ``point``, shape (3, 3).
    point : array_like
        Reference point O of ``stiffness`` (m), shape (2,).
    what : str
        Name of the structure for the error message.

    Returns
    -------
    numpy.ndarray
        Elastic centre (m), shape (2,), in the frame of ``point``.

    Raises
    ------
    JointModelError
        If the translational block is singular: such a structure can translate freely and has no elastic centre.
    """
    k = _floats(stiffness)
    block = k[:2, :2]
    condition = np.linalg.cond(block)
    if not condition < _MAX_TRANSLATIONAL_CONDITION:
        raise JointModelError(
            f"{what}: the translational block {block.tolist()} N/m is singular (condition number {condition:.3g}); "
            "the structure can translate without resistance and has no elastic centre"
        )
    q = _floats(scipy.linalg.solve(block, k[:2, 2], assume_a="sym"))
    return _floats(point) + _floats([q[1], -q[0]])


def sheet_offsets(n_sheets: int, sheet_thickness: float) -> FloatArray:
    """Offsets ``dy_i`` (m) of the mid-planes of N touching sheets from the package axis, shape (N,)."""
    return _floats((np.arange(n_sheets) - (n_sheets - 1) / 2.0) * sheet_thickness)


def _is_finite_number(value: object) -> TypeGuard[numbers.Real]:
    # bool is an int, but True as a thickness is a mistake in the input, not 1 m.
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


def _check_positive(owner: str, field: str, value: object, unit: str) -> None:
    """Raise unless ``value`` is a finite number > 0."""
    require(_is_finite_number(value) and float(value) > 0.0, field, value, f"a finite number > 0 in {unit}",
            owner=f"{owner}: ", error=JointModelError)


def _check_finite(owner: str, field: str, value: object) -> None:
    """Raise unless ``value`` is a finite number."""
    require(_is_finite_number(value), field, value, "a finite number", owner=f"{owner}: ", error=JointModelError)


@dataclass(frozen=True)
class Link:
    """One flexible link: N touching sheets (or one monolithic block of the same total thickness).

    Parameters
    ----------
    n_sheets : int
        Number of sheets N >= 1.
    sheet_thickness : float
        In-plane thickness t of one sheet (m); the package is N t thick.
    free_length : float
        Free length L between the clamps (m).
    width : float
        Out-of-plane width w of the sheets (m). Default: the assumption :data:`DEFAULT_SHEET_WIDTH`.
    centre : tuple of float
        Centre S of the link in the joint frame (m), shape (2,).
    angle : float
        Angle alpha of the link axis from the joint frame's x axis (rad).
    youngs_modulus : float
        E (Pa).
    poisson_ratio : float
        nu (-), -1 < nu <= 0.5.
    monolithic : bool
        True models one solid block of thickness N t instead of the package.
    shear : bool
        False switches off Timoshenko shear (Phi = 0).
    name : str
        Label used in messages and reports.
    """

    n_sheets: int
    sheet_thickness: float
    free_length: float
    width: float = DEFAULT_SHEET_WIDTH
    centre: tuple[float, float] = (0.0, 0.0)
    angle: float = 0.0
    youngs_modulus: float = STEEL_YOUNGS_MODULUS
    poisson_ratio: float = STEEL_POISSON_RATIO
    monolithic: bool = False
    shear: bool = True
    name: str = ""

    def __post_init__(self) -> None:
        label = self.label
        if isinstance(self.n_sheets, bool) or not isinstance(self.n_sheets, int) or self.n_sheets < 1:
            raise JointModelError(f"{label}: n_sheets must be an integer >= 1, got {self.n_sheets!r}")
        _check_positive(label, "sheet_thickness", self.sheet_thickness, "m")
        _check_positive(label, "free_length", self.free_length, "m")
        _check_positive(label, "width", self.width, "m")
        _check_positive(label, "youngs_modulus", self.youngs_modulus, "Pa")
        _check_finite(label, "poisson_ratio", self.poisson_ratio)
        if not -1.0 < self.poisson_ratio <= 0.5:
            raise JointModelError(f"{label}: poisson_ratio must lie in (-1, 0.5], got {self.poisson_ratio!r}")
        _check_finite(label, "angle", self.angle)
        for flag in ("monolithic", "shear"):
            if not isinstance(getattr(self, flag), bool):
                raise JointModelError(f"{label}: {flag} must be true or false, got {getattr(self, flag)!r}")
        try:
            centre = tuple(self.centre)
        except TypeError:
            centre = ()
        if len(centre) != 2:
            raise JointModelError(f"{label}: centre must be a point (x, y) in m, got {self.centre!r}")
        for axis, value in zip("xy", centre, strict=True):
            _check_finite(label, f"centre {axis}", value)
        # Store plain floats so that equal links compare and hash equal whatever sequence type was passed.
        object.__setattr__(self, "centre", (float(centre[0]), float(centre[1])))

    @property
    def label(self) -> str:
        """The link's name for messages: ``link 'A'``, or ``unnamed link``."""
        return f"link {self.name!r}" if self.name else "unnamed link"

    @property
    def thickness(self) -> float:
        """Total in-plane thickness N t of the package or block (m)."""
        return self.n_sheets * self.sheet_thickness

    def _element(self, thickness: float) -> FloatArray:
        """Centre stiffness of one beam of this link's material, width and length, shape (3, 3)."""
        return beam_centre_stiffness(
            thickness, self.width, self.free_length, self.youngs_modulus, self.poisson_ratio, shear=self.shear
        )

    def local_stiffness(self) -> FloatArray:
        """Stiffness at the link centre S in the link's local axes.

        A package is the sum of its N sheets, each a beam of thickness t at the offset ``dy_i`` from the axis,
        transferred to S (paper Eq. 10, 11 at ``dx = 0``): ``diag(N k_x^e, N k_y^e, N^3 k_gamma^e)``, since
        ``sum dy_i^2 k_x^e = (N^3 - N) k_gamma^e`` for touching sheets. A monolithic link is one beam of thickness
        N t. Axial and rotational stiffness are then equal, the bending stiffness of the package is lower by
        ``N^2 (1 + Phi_e) / (1 + N^2 Phi_e)``.

        Returns
        -------
        numpy.ndarray
            Shape (3, 3), diagonal, units as in the module docstring.
        """
        if self.monolithic:
            return self._element(self.thickness)
        offsets = np.zeros((self.n_sheets, 2))
        offsets[:, 1] = sheet_offsets(self.n_sheets, self.sheet_thickness)
        sheets = transfer_stiffness(self._element(self.sheet_thickness), offsets, (0.0, 0.0))
        return _floats(sheets.sum(axis=0))

    def stiffness(self, point: ArrayLike = (0.0, 0.0)) -> FloatArray:
        """Stiffness of the link at ``point`` in joint-frame components (rotated, then transferred from S).

        Parameters
        ----------
        point : array_like
            Reference point in the joint frame (m), shape (2,).

        Returns
        -------
        numpy.ndarray
            Shape (3, 3).
        """
        return transfer_stiffness(rotate_stiffness(self.local_stiffness(), self.angle), self.centre, point)


@dataclass(frozen=True)
class Joint:
    """A compliant joint: the parallel connection of its links, ``K = sum K_i`` (paper Eq. 14, 15 corrected).

    Parameters
    ----------
    links : sequence of Link
        At least one link; stored as a tuple.
    name : str
        Label used in messages and reports.
    """

    links: tuple[Link, ...]
    name: str = ""

    def __post_init__(self) -> None:
        links = tuple(self.links)
        if not links:
            raise JointModelError(f"{self._label()}: needs at least one link, got none")
        for index, link in enumerate(links):
            if not isinstance(link, Link):
                raise JointModelError(f"{self._label()}: link {index} must be a Link, got {type(link).__name__}")
        object.__setattr__(self, "links", links)

    def _label(self) -> str:
        return f"joint {self.name!r}" if self.name else "joint"

    def _link_label(self, index: int) -> str:
        name = self.links[index].name
        return f"link {index} ({name!r})" if name else f"link {index}"

    def stiffness(self, point: ArrayLike = (0.0, 0.0)) -> FloatArray:
        """Joint stiffness at ``point`` of the rigid body (joint frame, m), shape (3, 3)."""
        return _floats(sum(link.stiffness(point) for link in self.links))

    def elastic_centre(self) -> FloatArray:
        """Elastic centre of the joint (m), shape (2,); see :func:`elastic_centre` for the method.

        Raises
        ------
        JointModelError
            If the translational block is singular.
        """
        links = ", ".join(self._link_label(i) for i in range(len(self.links)))
        return elastic_centre(self.stiffness(), what=f"{self._label()} with {links}")

    def rotational_stiffness(self, point: ArrayLike) -> float:
        """Rotational stiffness about ``point``: moment per rotation with the point held, ``K_P[2, 2]`` (N*m/rad).

        It grows with the square of the distance from the elastic centre, where it is smallest.

        Parameters
        ----------
        point : array_like
            Centre of rotation in the joint frame (m), shape (2,), e.g. the geometric pivot.
        """
        return float(self.stiffness(point)[2, 2])

    def geometric_centre(self) -> FloatArray:
        """Geometric centre G: the point where the extended link axes meet (paper Section 3.1).

        The point p on every axis satisfies ``n_i . (p - S_i) = 0`` with ``n_i = (-sin alpha_i, cos alpha_i)``;
        the system is solved by least squares, which is exact for two links and lets more than two links be checked
        for a common point.

        Returns
        -------
        numpy.ndarray
            G in the joint frame (m), shape (2,).

        Raises
        ------
        JointModelError
            For fewer than two links, if all axes are parallel, or if more than two axes do not meet in one point.
        """
        if len(self.links) < 2:
            raise JointModelError(
                f"{self._label()}: a geometric centre needs at least two links whose axes cross, "
                f"got {len(self.links)} link"
            )
        angles = np.array([link.angle for link in self.links])
        normals = np.column_stack([-np.sin(angles), np.cos(angles)])
        centres = np.array([link.centre for link in self.links])
        # The largest |sin| between the first axis and any other tells whether any pair crosses at all.
        crossing = np.abs(np.sin(angles[1:] - angles[0]))
        if crossing.max() < _PARALLEL_TOLERANCE:
            links = " and ".join(self._link_label(i) for i in range(len(self.links)))
            degrees = ", ".join(f"{math.degrees(a):.6g} deg" for a in angles)
            raise JointModelError(
                f"{self._label()}: {links} are parallel (angles {degrees}); their axes do not meet, "
                "so the joint has no geometric centre"
            )
        point, *_ = np.linalg.lstsq(normals, np.einsum("ij,ij->i", normals, centres), rcond=None)
        miss = np.abs(normals @ point - np.einsum("ij,ij->i", normals, centres))
        worst = int(np.argmax(miss))
        if miss[worst] > _CONCURRENCY_TOLERANCE:
            raise JointModelError(
                f"{self._label()}: the link axes do not meet in one point; {self._link_label(worst)} misses the "
                f"best common point {point.tolist()} m by {miss[worst]:.3g} m"
            )
        return _floats(point)

    def with_monolithic(self, monolithic: bool = True) -> Joint:
        """The same joint with every link made monolithic (True) or packaged (False)."""
        return dataclasses.replace(
            self, links=tuple(dataclasses.replace(link, monolithic=monolithic) for link in self.links)
        )


LINK_TYPES: dict[str, Link] = {
    "A": Link(n_sheets=8, sheet_thickness=0.2e-3, free_length=11.7e-3, name="A"),
    "B": Link(n_sheets=8, sheet_thickness=0.2e-3, free_length=25.0e-3, name="B"),
}
"""The flexible links of Table 1, centred at the origin along x; the other fields are the module's defaults."""


@dataclass(frozen=True)
class Configuration:
    """A row of Table 1: link types (first, second), design pivot distance d_G (m) and pivot offset l_G (m)."""

    links: tuple[str, str]
    pivot_distance: float
    pivot_offset: float

    def __post_init__(self) -> None:
        for link_type in self.links:
            if link_type not in LINK_TYPES:
                raise JointModelError(f"configuration: unknown link type {link_type!r}, known: {sorted(LINK_TYPES)}")
        _check_positive("configuration", "pivot_distance", self.pivot_distance, "m")
        _check_finite("configuration", "pivot_offset", self.pivot_offset)


CONFIGURATIONS: dict[str, Configuration] = {
    name: Configuration(links=row.links, pivot_distance=row.pivot_distance, pivot_offset=row.pivot_offset)
    for name, row in TABLE1.items()
}
"""The joint configurations of Table 1 (design values, `flexgantry_ros.core.paper.TABLE1`)."""


# -- joint files ---------------------------------------------------------------------------------------------------
Point: TypeAlias = tuple[float, float]


def _number(where: str, key: str, value: object) -> float:
    # YAML 1.1 reads 210e9 (no dot) and 2e-4 (no dot) as strings: accept any text that Python reads as a float.
    if isinstance(value, int | float) and not isinstance(value, bool):
        return float(value)
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            pass
    raise JointModelError(f"{where}: {key} must be a number, got {value!r}")


def _integer(where: str, key: str, value: object) -> int:
    if isinstance(value, int) and not isinstance(value, bool):
        return value
    raise JointModelError(f"{where}: {key} must be an integer, got {value!r}")


def _flag(where: str, key: str, value: object) -> bool:
    if isinstance(value, bool):
        return value
    raise JointModelError(f"{where}: {key} must be true or false, got {value!r}")


def _text(where: str, key: str, value: object) -> str:
    if isinstance(value, str):
        return value
    raise JointModelError(f"{where}: {key} must be text, got {value!r}")


def _point(where: str, key: str, value: object) -> Point:
    if not isinstance(value, list) or len(value) != 2:
        raise JointModelError(f"{where}: {key} must be a list [x, y] in m, got {value!r}")
    return (_number(where, f"{key} x", value[0]), _number(where, f"{key} y", value[1]))


_LINK_FIELDS: dict[str, Callable[[str, str, object], object]] = {
    "name": _text,
    "n_sheets": _integer,
    "sheet_thickness": _number,
    "free_length": _number,
    "width": _number,
    "centre": _point,
    "angle": _number,
    "youngs_modulus": _number,
    "poisson_ratio": _number,
    "monolithic": _flag,
    "shear": _flag,
}
_REQUIRED_LINK_FIELDS = ("n_sheets", "sheet_thickness", "free_length")
_TOP_KEYS = ("name", "pivot", "links")


def _unknown_keys(where: str, mapping: dict[object, object], allowed: Sequence[str]) -> None:
    unknown = sorted(str(key) for key in mapping if key not in allowed)
    if unknown:
        raise JointModelError(f"{where}: unknown key(s) {', '.join(unknown)}; allowed: {', '.join(allowed)}")


def _parse_link(source: str, index: int, entry: object) -> Link:
    where = f"{source}: link {index}"
    if not isinstance(entry, dict):
        raise JointModelError(f"{where}: must be a mapping of link parameters, got {entry!r}")
    _unknown_keys(where, entry, tuple(_LINK_FIELDS))
    missing = [key for key in _REQUIRED_LINK_FIELDS if key not in entry]
    if missing:
        raise JointModelError(f"{where}: missing required key(s) {', '.join(missing)}")
    fields = {key: _LINK_FIELDS[key](where, key, value) for key, value in entry.items()}
    try:
        # Each value has passed its field's parser above, so the types match Link's fields.
        return Link(**fields)  # type: ignore[arg-type]
    except JointModelError as error:
        # Link names itself only by its name; the index locates it in the file.
        raise JointModelError(f"{where}: {error}") from None


def load_joint(path: str | os.PathLike[str]) -> tuple[Joint, Point | None]:
    """Read a joint from a YAML parameter file (schema in the module docstring).

    Parameters
    ----------
    path : path-like
        The file (schema: ``python -m flexgantry_ros.cli.joint_stiffness --help`` and that module's docstring).

    Returns
    -------
    tuple
        The joint, and the pivot (m, joint frame) if the file gives one, else None.

    Raises
    ------
    OSError
        If the file cannot be read.
    JointModelError
        If it is not UTF-8 YAML, or does not describe a valid joint; the message names the file and the problem
        (the YAML error's line, or the link index).
    """
    path = Path(path)
    where = str(path)
    try:
        document = load_yaml_bounded(path, MAX_JOINT_FILE_BYTES, "joint file")
    except UnicodeDecodeError as error:
        raise JointModelError(f"{where}: not a UTF-8 text file ({error.reason} at byte {error.start})") from None
    except yaml.YAMLError as error:
        raise JointModelError(f"{where}: not valid YAML: {' '.join(str(error).split())}") from None
    if not isinstance(document, dict):
        raise JointModelError(f"{where}: expected a mapping with a 'links' list, got {document!r}")
    _unknown_keys(where, document, _TOP_KEYS)
    entries = document.get("links")
    if not isinstance(entries, list) or not entries:
        raise JointModelError(f"{where}: 'links' must be a non-empty list of links, got {entries!r}")
    name = _text(where, "name", document.get("name", path.stem))
    pivot = _point(where, "pivot", document["pivot"]) if "pivot" in document else None
    links = tuple(_parse_link(where, index, entry) for index, entry in enumerate(entries))
    return Joint(links=links, name=name), pivot


def _axis_angle(centre: Sequence[float], target: Sequence[float]) -> float:
    """Angle (rad, in (-pi/2, pi/2]) of the line from ``centre`` through ``target``."""
    angle = math.atan2(target[1] - centre[1], target[0] - centre[0])
    if angle <= -math.pi / 2:
        return angle + math.pi
    if angle > math.pi / 2:
        return angle - math.pi
    return angle


def configuration_joints(
    name: str,
    *,
    monolithic: bool = False,
    width: float = DEFAULT_SHEET_WIDTH,
    link_spacing: float = DEFAULT_LINK_SPACING,
    rail_distance: float = RAIL_DISTANCE,
    youngs_modulus: float = STEEL_YOUNGS_MODULUS,
    poisson_ratio: float = STEEL_POISSON_RATIO,
) -> tuple[Joint, Joint]:
    """The two joints of a configuration of Table 1, with the layout assumed below.

    Joint frames. Each joint has its own frame, parallel to the gantry frame (x along the bridge, y along the rails),
    with its origin where the bridge's centre line (y of the stage centre C) crosses the joint's rail axis. The joint
    of drive 1 sits on the rail at X = +rail_distance/2 of the gantry frame, that of drive 2 at X = -rail_distance/2
    (drive 1 is on the +X side, as ``phi = (x1 - x2) / d_G`` of Eq. 1 requires).

    Pivots. The pivots lie at X = +-d_G/2, Y = l_G of the gantry frame (Section 2), so in its own frame the joint of
    drive 1 has its geometric centre at ``G = (-(rail_distance - d_G)/2, l_G)``: for all four configurations inside
    the rail span, 30.2 mm (1a), 84.8 mm (1b), 8.4 mm (2a) and 106.6 mm (2b) towards the stage centre. The joint of
    drive 2 is its mirror image (x -> -x, alpha -> -alpha).

    Links (assumption; the paper gives no drawing dimensions). Both link centres lie on the joint's rail axis
    (x = 0), ``link_spacing`` apart in y, and each link axis passes through G:

    - configurations 1a, 1b (links A, A): centres at ``y = l_G +- link_spacing/2``, symmetric about the pivot line;
    - configurations 2a, 2b (links B, A): link B lies on the pivot line ``y = l_G`` along the bridge (alpha = 0), so
      that the B links of the two joints share one axis as Section 5.2 describes; link A is centred at
      ``y = l_G - link_spacing``.

    Parameters
    ----------
    name : str
        "1a", "1b", "2a" or "2b".
    monolithic : bool
        True gives the variant with monolithic blocks of the same total thickness.
    width : float
        Out-of-plane sheet width (m).
    link_spacing : float
        Distance between the centres of a joint's two links (m).
    rail_distance : float
        Distance between the rails (m).
    youngs_modulus : float
        E (Pa).
    poisson_ratio : float
        nu (-).

    Returns
    -------
    tuple of Joint
        (joint of drive 1, joint of drive 2), each in its own frame; their geometric centres are the pivots.

    Raises
    ------
    JointModelError
        For an unknown name (the message lists the valid ones) or invalid dimensions.
    """
    if name not in CONFIGURATIONS:
        raise JointModelError(
            f"unknown joint configuration {name!r}; valid configurations are {', '.join(sorted(CONFIGURATIONS))}"
        )
    _check_positive(f"configuration {name!r}", "link_spacing", link_spacing, "m")
    _check_positive(f"configuration {name!r}", "rail_distance", rail_distance, "m")
    config = CONFIGURATIONS[name]
    pivot = (-(rail_distance - config.pivot_distance) / 2.0, config.pivot_offset)
    if config.links == ("A", "A"):
        centres = ((0.0, pivot[1] + link_spacing / 2.0), (0.0, pivot[1] - link_spacing / 2.0))
    else:
        centres = ((0.0, pivot[1]), (0.0, pivot[1] - link_spacing))

    def build(side: float, drive: int) -> Joint:
        links = []
        for index, (link_type, centre) in enumerate(zip(config.links, centres, strict=True)):
            mirrored = (side * centre[0], centre[1])
            links.append(
                dataclasses.replace(
                    LINK_TYPES[link_type],
                    width=width,
                    centre=mirrored,
                    angle=_axis_angle(mirrored, (side * pivot[0], pivot[1])),
                    youngs_modulus=youngs_modulus,
                    poisson_ratio=poisson_ratio,
                    monolithic=monolithic,
                    name=f"{link_type}{index + 1}",
                )
            )
        return Joint(links=tuple(links), name=f"{name} drive {drive}")

    return build(1.0, 1), build(-1.0, 2)


def bridge_yaw_stiffness(
    configuration: str = "", *, joint_file: str | os.PathLike[str] = "", monolithic: bool = False
) -> float:
    """Rotational stiffness of the bridge's yaw that the two joints give, N*m/rad.

    The kinematics (Eq. 1) make the bridge turn by ``phi = (x1 - x2) / d_G`` about each drive's pivot relative to
    that drive's carriage, which the rails keep from turning. Both joints are therefore twisted by ``phi`` about
    their own pivots and resist in parallel: ``M = (k_1 + k_2) phi`` with ``k_i`` the rotational stiffness of joint
    ``i`` about its pivot. Held by the drives through the pivots, that moment is the pair of forces
    ``-+M / d_G`` of Eq. 6, a spring ``(k_1 + k_2) / d_G^2`` between the two Y drives.

    Parameters
    ----------
    configuration : str
        A configuration of Table 1 ("1a", "1b", "2a", "2b"; its assumed layout: `configuration_joints`), or "" for
        none.
    joint_file : path-like
        A joint file (`load_joint`), used for both joints (the second is its mirror image, which has the same
        stiffness about its pivot): the file's pivot, or else its geometric centre. Takes precedence over
        ``configuration``.
    monolithic : bool
        Monolithic links in place of every sheet package.

    Returns
    -------
    float
        ``k_1 + k_2``; 0.0 when neither a configuration nor a file is given (no joints modelled).

    Raises
    ------
    JointModelError
        An unknown configuration, or a joint file that does not describe a valid joint (the message says why).
    OSError
        The joint file cannot be read.
    """
    if os.fspath(joint_file):
        joint, pivot = load_joint(joint_file)
        if monolithic:
            joint = joint.with_monolithic(True)
        centre = np.asarray(pivot) if pivot is not None else joint.geometric_centre()
        return 2.0 * joint.rotational_stiffness(centre)
    if not configuration:
        return 0.0
    return sum(joint.rotational_stiffness(joint.geometric_centre())
               for joint in configuration_joints(configuration, monolithic=monolithic))


# -- skew limit -------------------------------------------------------------------------------------------------
SPRING_STEEL_ALLOWABLE_STRESS = 400e6
"""Allowable stress of the links' spring-steel sheets (Pa), a parameter of the skew limit (`max_x_rel`).

Assumption: 40 % of the yield strength of spring-tempered stainless strip, 1014 MPa for AISI 301 / EN 1.4310
(X10CrNi18-8; Wikipedia, "Spring steel", table of common grades), and a third of the lowest tensile strength of
hardened and tempered carbon spring-steel strip, 1200 MPa for C67S/C75S (EN 10132-4:2000, mechanical properties
after hardening and tempering). The paper gives no material data; the fraction leaves room for the many bending
cycles of an experiment (fatigue) and for stress concentration at the clamps.
"""


def link_stress_per_twist(link: Link, pivot: ArrayLike) -> float:
    """Largest normal stress in a link per unit twist of the rigid body about ``pivot``, Pa/rad.

    Kinematics (the beam model of Section 3, `beam_centre_stiffness`). A twist ``phi`` of the body about the pivot
    G is a rotation ``phi`` about the link centre S plus the translation ``phi x (S - G)`` of S. With ``r = S - G``
    in the link's axes (``r_x`` along the link, ``r_y`` across it), S moves by ``phi r_x`` across the link and by
    ``-phi r_y`` along it. Each beam of the link (a sheet of thickness t at the offset ``dy`` from the link axis,
    or the monolithic block of thickness N t at ``dy = 0``) is clamped at the ground; at its body end it

    - turns by ``phi`` about S: the curvature ``phi / L`` along the whole beam, the bending stress
      ``E t phi / (2 L)`` at its surfaces (the sheet formula ``sigma = E t phi / (2 L)``), and the axial strain
      ``phi dy / L`` of a sheet off the axis;
    - moves across by ``phi r_x`` without turning: the S-bend of a clamped-guided beam, end curvature
      ``6 phi r_x / ((1 + Phi) L^2)`` (end moment ``6 E I v / ((1 + Phi) L^2)`` of the Timoshenko element);
    - moves along by ``-phi r_y``: the axial strain ``phi r_y / L``.

    The largest stress is at a clamp, on the outer surface of the outermost sheet, where these add::

        sigma / phi = E / L * ( t/2 * (1 + 6 |r_x| / ((1 + Phi) L)) + |r_y| + (N - 1) t / 2 )

    (N = 1 and t = N t_sheet for a monolithic link). For one sheet whose centre is the pivot this is the sheet
    formula ``E t / (2 L)``.

    Parameters
    ----------
    link : Link
    pivot : array_like, shape (2,)
        Centre of the twist in the joint frame (m), e.g. `Joint.geometric_centre`.

    Returns
    -------
    float
        ``sigma_max / phi`` (Pa/rad), > 0.
    """
    r = _floats(link.centre) - _floats(pivot)
    along = math.cos(link.angle) * r[0] + math.sin(link.angle) * r[1]
    across = -math.sin(link.angle) * r[0] + math.cos(link.angle) * r[1]
    beam = link.thickness if link.monolithic else link.sheet_thickness
    outermost = 0.0 if link.monolithic else 0.5 * (link.n_sheets - 1) * link.sheet_thickness
    length = link.free_length
    phi = shear_parameter(beam, length, link.youngs_modulus, link.poisson_ratio) if link.shear else 0.0
    bending = 0.5 * beam * (1.0 + 6.0 * abs(along) / ((1.0 + phi) * length))
    return float(link.youngs_modulus / length * (bending + abs(across) + outermost))


def max_joint_twist(
    joint: Joint, pivot: ArrayLike | None = None, allowable_stress: float = SPRING_STEEL_ALLOWABLE_STRESS
) -> float:
    """Largest twist of a joint about its pivot before a sheet reaches ``allowable_stress``, rad.

    Parameters
    ----------
    joint : Joint
    pivot : array_like, shape (2,), optional
        Centre of the twist (m, joint frame); default the joint's geometric centre.
    allowable_stress : float
        Pa, > 0 (default `SPRING_STEEL_ALLOWABLE_STRESS`).

    Returns
    -------
    float
        ``allowable_stress / max_i(sigma_i / phi)`` over the joint's links (`link_stress_per_twist`).
    """
    _check_positive(joint._label(), "allowable_stress", allowable_stress, "Pa")
    centre = joint.geometric_centre() if pivot is None else _floats(pivot)
    return float(allowable_stress) / max(link_stress_per_twist(link, centre) for link in joint.links)


def max_x_rel(
    configuration: str = "",
    *,
    joint_file: str | os.PathLike[str] = "",
    monolithic: bool = False,
    pivot_distance: float | None = None,
    allowable_stress: float = SPRING_STEEL_ALLOWABLE_STRESS,
) -> float:
    """The skew limit: the largest ``|x1 - x2|`` the joints allow, m.

    Eq. (1) turns the bridge by ``phi = (x1 - x2) / d_G`` about each drive's pivot, which twists both joints by
    ``phi`` (`bridge_yaw_stiffness`), so ``|x1 - x2| <= d_G * min(phi_max_1, phi_max_2)`` with ``phi_max`` of
    `max_joint_twist`.

    Parameters
    ----------
    configuration : str
        A configuration of Table 1; its joints (`configuration_joints`) and its design d_G.
    joint_file : path-like
        A joint file (`load_joint`) for both joints, as in `bridge_yaw_stiffness` (takes precedence); its pivot or
        geometric centre. Needs ``pivot_distance``.
    monolithic : bool
        Monolithic links in place of every sheet package.
    pivot_distance : float, optional
        d_G (m), > 0; default the configuration's design value (Table 1).
    allowable_stress : float
        Pa, > 0.

    Returns
    -------
    float
        m.

    Raises
    ------
    JointModelError
        No configuration or joint file, an unknown configuration, a joint file without d_G, or an invalid value.
    OSError
        The joint file cannot be read.
    """
    if os.fspath(joint_file):
        joint, pivot = load_joint(joint_file)
        joints: tuple[tuple[Joint, ArrayLike | None], ...] = (
            (joint.with_monolithic(True) if monolithic else joint, pivot),
        )
        if pivot_distance is None:
            raise JointModelError(f"{os.fspath(joint_file)}: the skew limit of a joint file needs the pivot distance")
    elif configuration:
        joints = tuple((j, None) for j in configuration_joints(configuration, monolithic=monolithic))
        if pivot_distance is None:
            pivot_distance = CONFIGURATIONS[configuration].pivot_distance
    else:
        raise JointModelError("the skew limit needs a configuration or a joint file")
    _check_positive("skew limit", "pivot_distance", pivot_distance, "m")
    return float(pivot_distance) * min(max_joint_twist(j, p, allowable_stress) for j, p in joints)
