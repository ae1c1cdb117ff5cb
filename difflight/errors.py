"""The one exception a user's mistake raises.

Every check at the boundary (scene files, meshes, images, parameter names) raises
`InputError` with a message that names the input and says what was expected. The command
line prints that message on one line and exits with code 2; nothing else reaches the user
as a traceback.
"""

from __future__ import annotations

import os
import sys

_PACKAGE = os.path.dirname(os.path.abspath(__file__)) + os.sep


class InputError(ValueError):
    """Bad input from the user: the message names the input and what was expected."""


def outside_stacklevel() -> int:
    """The ``stacklevel`` for `warnings.warn` that names the first frame outside difflight,
    called in the function that warns: a warning raised deep in a render or a fit then points
    at the user's line, however many of difflight's calls lie between (the outermost frame
    where all of them are difflight's, as on the command line)."""
    frame, level = sys._getframe(2), 2
    while frame.f_back is not None and frame.f_code.co_filename.startswith(_PACKAGE):
        frame, level = frame.f_back, level + 1
    return level


def first_line(exc: BaseException) -> str:
    """The first line of an exception's message (its type's name where it has none): what a
    one-line error keeps of a library's message, which may run over several lines."""
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def require(ok: bool, where: str, expected: str, got: object = None) -> None:
    """Raise `InputError("<where>: expected <expected>, got <got>")` unless `ok`."""
    if not ok:
        tail = "" if got is None else f", got {got!r}"
        raise InputError(f"{where}: expected {expected}{tail}")
