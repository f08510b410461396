"""The plausibility gate of a Section 5.1 result: a pivot distance no machine of the design could have is an error.

A fit can succeed on data that are wrong as a whole (a yaw exported in µrad and read as rad, a design file of
another machine, readings paired with the wrong encoder samples): its d_G is then far from the design, or its
residuals far above the laser's noise. `pivot_fit_problem` says why such a fit is no result; `pivot_result`
(`flexgantry_ros.core.calibration.pivot`), which the calibration node, the ROS-free simulations and the bag
calibration all call, makes it an ``error``; the laser import checks the d_G its data imply with
`pivot_distance_problem` before it writes a bag, and a sweep the d_G = 1/p1 of the p1 it is given. The bounds are
the calibration's ``plausibility.*`` parameters (`flexgantry_ros.core.calibration.params.CalibrationParams`). The
core holds no bound on d_G from the joints' geometry alone: the skew limit bounds x_rel, not d_G.
"""

from __future__ import annotations

from flexgantry_ros.core.calibration.params import CalibrationParams
from flexgantry_ros.core.calibration.pivot_fit import PivotFit


def pivot_distance_problem(pivot_distance: float, params: CalibrationParams,
                           what: str = "identified d_G") -> str | None:
    """Why a pivot distance (m) is not one a machine of the design can have, or None when it is plausible.

    It must lie within ``plausibility.max_deviation`` (a fraction) of ``design.pivot_distance``; ``what`` names the
    number in the message.
    """
    design, bound = params.design_pivot_distance, params.max_deviation
    deviation = pivot_distance / design - 1.0
    if abs(deviation) <= bound:
        return None
    ratio = pivot_distance / design
    hint = (f" (about {1.0 / ratio:.0e} times too small: a yaw in another unit than rad?)" if ratio < 1e-2 else
            f" (about {ratio:.0e} times too large: a yaw in another unit than rad?)" if ratio > 1e2 else
            " (is design.pivot_distance this machine's?)")
    return (f"{what} = {pivot_distance:.6g} m is {deviation:+.1%} from the design {design!r} m: expected "
            f"within {bound:.0%} of it (plausibility.max_deviation){hint}")


def pivot_fit_problem(fit: PivotFit, params: CalibrationParams) -> str | None:
    """Why a Section 5.1 fit is no result a machine of the design can give, or None when it is plausible.

    Its d_G must pass `pivot_distance_problem`, and its mean absolute residual (rad) may be at most
    ``plausibility.max_residual_ratio`` times the laser's stated noise ``yaw_noise`` (rad; 0: not checked).
    """
    problem = pivot_distance_problem(fit.pivot_distance, params)
    if problem is not None:
        return problem
    if params.yaw_noise > 0.0 and fit.residual_mean_abs > params.max_residual_ratio * params.yaw_noise:
        return (f"the fit's mean absolute residual {fit.residual_mean_abs:.3g} rad is "
                f"{fit.residual_mean_abs / params.yaw_noise:.3g} times the laser's stated noise yaw_noise = "
                f"{params.yaw_noise!r} rad: expected at most {params.max_residual_ratio:g} times "
                "(plausibility.max_residual_ratio); the yaw does not follow x_rel on a line (a yaw unit, stamps or "
                "a clock offset wrong?)")
    return None
