"""One exception hierarchy: every message names the bad value and what would be valid."""

from __future__ import annotations

from collections.abc import Iterable


class TankctlError(Exception):
    """Base class of every error tankctl raises on purpose."""


def count(n: int, noun: str) -> str:
    """'1 value', '3 values': a count with its noun in the right number."""
    return f"{n} {noun if n == 1 else noun + 's'}"


def _spelled(value: object) -> str:
    """repr, with the spec's own (YAML) spelling of true, false and null, inside lists and mappings too."""
    if value is True or value is False:
        return "true" if value else "false"
    if value is None:
        return "null"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_spelled(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{_spelled(k)}: {_spelled(v)}" for k, v in value.items()) + "}"
    return repr(value)


def shown(value: object, limit: int = 120) -> str:
    """The value on one line as a spec writes it, shortened: messages stay one readable line
    whatever the input."""
    text = " ".join(_spelled(value).split())
    return text if len(text) <= limit else text[: limit - 4] + " ..."


class RunFailedError(TankctlError):
    """A run the command made failed (a closed loop diverged): the input was valid, the result
    is not; the CLI exits 3, as for any failed check, not 2 (bad input)."""


class SpecError(TankctlError):
    """A task spec field has a bad value."""

    def __init__(self, field: str, value: object, valid: str):
        self.field, self.value, self.valid = field, value, valid
        if isinstance(value, str) and value == "<missing>":
            super().__init__(f"{field}: missing; expected {valid}")
        else:
            super().__init__(f"{field}: {shown(value)} is not valid; expected {valid}")


class UnknownNameError(TankctlError):
    """A robot, frame or joint name that does not exist."""

    def __init__(self, kind: str, name: str, valid: Iterable[str], field: str | None = None):
        self.kind, self.name, self.valid = kind, name, sorted(valid)
        where = f"{field}: " if field else ""
        listed = ", ".join(self.valid)
        super().__init__(f"{where}unknown {kind} {name!r}; valid {kind}s are: {listed}")


class OutputPathError(TankctlError):
    """An output file or folder that cannot be written (checked before any work is done)."""

    def __init__(self, flag: str, path: object, problem: str):
        self.flag, self.path = flag, path
        super().__init__(f"{flag} {str(path)!r}: {problem}")


class BridgeError(TankctlError):
    """The Pinocchio/CasADi bridge could not be built or run."""


class CompileError(TankctlError):
    """The system compiler failed on generated code; carries the command and its output."""


class ControllerStatusError(TankctlError):
    """A compiled or numeric controller step returned a non-zero status."""

    def __init__(self, status: int, message: str):
        self.status = status
        super().__init__(f"controller step failed with status {status}: {message}")
