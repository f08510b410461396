"""Exceptions raised by the core. Each subclasses a builtin so callers can catch broadly or precisely."""


class ConfigurationError(ValueError):
    """A parameter set is invalid: the message names the parameter, its value and what is allowed."""


class CalibrationError(ValueError):
    """The data cannot give a meaningful calibration: the message says what is missing."""


class JointModelError(ValueError):
    """A compliant-joint description is invalid or degenerate: the message names the link and the problem."""


def invalid(name: str, value: object, expected: str, *, owner: str = "",
            error: type[ValueError] = ConfigurationError) -> ValueError:
    """The error for a value that is not allowed, in the one wording of the core's checks:
    ``<owner><name> = <value!r> is invalid: expected <expected>`` (``owner`` a prefix such as ``"SweepParams."``)."""
    return error(f"{owner}{name} = {value!r} is invalid: expected {expected}")


def require(condition: bool, name: str, value: object, expected: str, *, owner: str = "",
            error: type[ValueError] = ConfigurationError) -> None:
    """Raise `invalid` (a `ConfigurationError`, or ``error``) unless ``condition`` holds."""
    if not condition:
        raise invalid(name, value, expected, owner=owner, error=error)
