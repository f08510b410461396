"""Exceptions raised by the core. Each subclasses a builtin so callers can catch broadly or precisely."""


class ConfigurationError(ValueError):
    """A parameter set is invalid: the message names the parameter, its value and what is allowed."""


class CalibrationError(ValueError):
    """The data cannot give a meaningful calibration: the message says what is missing."""


class JointModelError(ValueError):
    """A compliant-joint description is invalid or degenerate: the message names the link and the problem."""
