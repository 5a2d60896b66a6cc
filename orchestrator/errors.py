"""Exceptions of the co-simulation master."""

from __future__ import annotations

__all__ = ["ConfigError", "AlgebraicLoopError", "FmuCallError", "shown"]


def shown(value) -> str:
    """``value`` as a message quotes it: its ``repr``, abbreviated when long (a
    5000-digit integer, a binary string) so that an error message stays one line."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10**30:
        return f"<an integer of {len(str(abs(value)))} digits>"
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


class ConfigError(ValueError):
    """The system description is invalid; ``problems`` lists every problem found.

    Parameters
    ----------
    problems : list of str
        One sentence per problem, each naming the field, the value and what is
        allowed.
    """

    def __init__(self, problems: list[str] | str) -> None:
        self.problems = [problems] if isinstance(problems, str) else list(problems)
        super().__init__(self._text())

    #: How many problems the message lists before it counts the rest.
    SHOWN = 20

    def _text(self) -> str:
        if len(self.problems) == 1:
            return self.problems[0]
        lines = [f"  - {p}" for p in self.problems[:self.SHOWN]]
        if len(self.problems) > self.SHOWN:
            lines.append(f"  ... and {len(self.problems) - self.SHOWN} more")
        return f"{len(self.problems)} problems:\n" + "\n".join(lines)


class AlgebraicLoopError(ConfigError):
    """The declared direct feedthrough forms a loop: no Gauss-Seidel order exists."""


class FmuCallError(RuntimeError):
    """An FMU returned an error status, or a non-finite output, during the run.

    Attributes
    ----------
    instance : str
        The FMU instance.
    time : float
        Communication point at which the call failed [s].
    call : str
        The FMI function.
    fmu_message : str
        What the FMU logged (empty if nothing).
    """

    def __init__(self, instance: str, time: float, call: str, status: str, fmu_message: str = ""):
        self.instance = instance
        self.time = time
        self.call = call
        self.status = status
        self.fmu_message = fmu_message
        text = f"{instance} failed at t = {time:.6g} s: {call} returned {status}"
        if fmu_message:
            text += f": {fmu_message}"
        super().__init__(text)
