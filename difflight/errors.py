"""The one exception a user's mistake raises.

Every check at the boundary (scene files, meshes, images, parameter names) raises
`InputError` with a message that names the input and says what was expected. The command
line prints that message on one line and exits with code 2; nothing else reaches the user
as a traceback.
"""

from __future__ import annotations


class InputError(ValueError):
    """Bad input from the user: the message names the input and what was expected."""


def require(ok: bool, where: str, expected: str, got: object = None) -> None:
    """Raise `InputError("<where>: expected <expected>, got <got>")` unless `ok`."""
    if not ok:
        tail = "" if got is None else f", got {got!r}"
        raise InputError(f"{where}: expected {expected}{tail}")
