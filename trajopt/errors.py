"""Error types: bad input versus a fault of the program.

Every check that refuses a value, a file, an option or a key raises :class:`InputError`, with a
message naming the item at fault (``agent K``, ``edge (I, J)``, the key and the file). It is a
``ValueError``, so ``except ValueError`` keeps working. The command line (:mod:`trajopt.cli`)
answers an ``InputError`` with one ``error:`` line and status 2; any other exception escaping a
command is a fault of trajopt (or of a library under it), answered with one ``internal error:``
line and status 1 (``TRAJOPT_TRACEBACK=1`` prints the traceback), so that a program fault deep
inside a long run never reads as bad input.
"""

from __future__ import annotations


class InputError(ValueError):
    """Bad input, refused with a message that names the item at fault.

    Examples
    --------
    >>> from trajopt.errors import InputError
    >>> from trajopt.lie import hat
    >>> try:
    ...     hat([1.0, 2.0])
    ... except InputError as exc:
    ...     print(exc)
    hat expects shape (..., 3), got (2,)
    >>> issubclass(InputError, ValueError)
    True
    """


def recordable_error(exc: BaseException) -> bool:
    """Whether an exception from a controller or its solver is a failure to record (the run goes
    on): any ``Exception``, and a Rust panic inside a solver (pyo3 raises it as
    ``PanicException``, a ``BaseException``); not ``KeyboardInterrupt`` or ``SystemExit``.

    Examples
    --------
    >>> from trajopt.errors import recordable_error
    >>> recordable_error(ZeroDivisionError()), recordable_error(KeyboardInterrupt())
    (True, False)
    """
    return isinstance(exc, Exception) or type(exc).__name__ == "PanicException"


__all__ = ["InputError", "recordable_error"]
