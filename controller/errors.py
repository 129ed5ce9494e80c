"""The project's one exception tree.

Every error carries the data a caller needs to react, and a message that says what was wrong,
the allowed range, and what the user can do. Each class maps to one safety reaction (see
docs/decisions.md, "Errors and safety reactions"):

- ``InputError``: a bad argument or setting; rejected, nothing moves, the previous command stays.
- ``UnreachablePose``: a target outside the workspace; rejected, the device holds.
- ``SingularConfiguration``: a quantity undefined at this configuration; the caller uses its
  documented fallback (the swivel angle at a straight elbow, for instance).
- ``JointLimitError``: a solution outside the joint limits; rejected, the device holds.
- ``DeviceFault`` (and the server's subclasses): the device falls to its safe state.
"""

from __future__ import annotations


class ExoError(Exception):
    """Base of every error raised on purpose by the EXO-UL7 platform."""


class InputError(ExoError, ValueError):
    """An argument has the wrong shape, type, or value.

    ``field`` names the argument, ``allowed`` says what would have been accepted.
    """

    def __init__(self, field: str, problem: str, allowed: str):
        self.field = field
        self.problem = problem
        self.allowed = allowed
        super().__init__(f"{field}: {problem}; allowed: {allowed}")


class UnreachablePose(ExoError):
    """The requested tool pose cannot be reached by the arm.

    ``distance_m`` is how far (metres) the wrist target lies outside the reachable shell.
    """

    def __init__(self, message: str, distance_m: float):
        self.distance_m = float(distance_m)
        super().__init__(f"{message} (out of reach by {self.distance_m * 1000:.1f} mm)")


class SingularConfiguration(ExoError):
    """A quantity is undefined at this configuration (e.g. the swivel angle, elbow straight)."""

    def __init__(self, message: str, quantity: str):
        self.quantity = quantity
        super().__init__(message)


class JointLimitError(ExoError):
    """A joint angle lies outside its limit. ``joint`` is 1-based as in the dissertation."""

    def __init__(self, joint: int, value_rad: float, lower_rad: float, upper_rad: float):
        import math

        self.joint = joint
        self.value_rad = value_rad
        self.lower_rad = lower_rad
        self.upper_rad = upper_rad
        super().__init__(
            f"joint {joint}: {math.degrees(value_rad):.2f} deg is outside its limits; "
            f"allowed: {math.degrees(lower_rad):.1f} .. {math.degrees(upper_rad):.1f} deg"
        )


class DeviceFault(ExoError):
    """The device or its data cannot be trusted: the device must fall to its safe state."""

    def __init__(self, message: str, code: str = "device"):
        self.code = code
        super().__init__(message)


class StartError(ExoError):
    """A process of the platform (the hardware loop, the mock device) did not start; the message
    says which and why."""
