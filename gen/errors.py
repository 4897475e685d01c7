"""One exception hierarchy: every message names the bad value and what would be valid."""

from __future__ import annotations

from collections.abc import Iterable


class TankctlError(Exception):
    """Base class of every error tankctl raises on purpose."""


class SpecError(TankctlError):
    """A task spec field has a bad value."""

    def __init__(self, field: str, value: object, valid: str):
        self.field, self.value, self.valid = field, value, valid
        if value == "<missing>":
            super().__init__(f"{field}: missing; expected {valid}")
        else:
            super().__init__(f"{field}: {value!r} is not valid; expected {valid}")


class UnknownNameError(TankctlError):
    """A robot, frame or joint name that does not exist."""

    def __init__(self, kind: str, name: str, valid: Iterable[str], field: str | None = None):
        self.kind, self.name, self.valid = kind, name, sorted(valid)
        where = f"{field}: " if field else ""
        listed = ", ".join(self.valid)
        super().__init__(f"{where}unknown {kind} {name!r}; valid {kind}s are: {listed}")


class BridgeError(TankctlError):
    """The Pinocchio/CasADi bridge could not be built or run."""


class CompileError(TankctlError):
    """The system compiler failed on generated code; carries the command and its output."""


class ControllerStatusError(TankctlError):
    """A compiled or numeric controller step returned a non-zero status."""

    def __init__(self, status: int, message: str):
        self.status = status
        super().__init__(f"controller step failed with status {status}: {message}")
