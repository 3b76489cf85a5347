"""The library's error classes (docs/ARCHITECTURE.md, Errors).

``InputError`` is bad input from the caller: an argument, a spec string, a table or data that cannot support
the fit asked for. Its message names what is wrong. The surfaces catch it and only it: the CLI exits with
status 2, the service answers 4xx application/problem+json, a study records the run as failed. Anything
else (numpy's LinAlgError, a broadcasting error, a KeyError) is a bug or an internal failure and surfaces as
one: a traceback, HTTP 500 with an error id in the server log.
"""

from __future__ import annotations


class InputError(ValueError):
    """Bad input from the caller; the message names the argument, field or column at fault, and ``field``
    (when given) is the name of the request field a surface can point at (e.g. "cost", "gait")."""

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field


class NoMotionError(InputError):
    """The gait does not move (zero cost): its efficiency and gradient are undefined. Optimizers treat such a
    point as one without efficiency; everywhere else it is the caller's gait that is at fault."""
