"""One exception type for user errors (bad scene, bad paint, bad option).

The CLI turns :class:`UserError` into exit status 2 with its one-line message; anything else is an internal
error (exit 1, traceback with ``MATEDIT_DEBUG=1``).
"""
from __future__ import annotations


class UserError(Exception):
    """A problem with something the user gave us, with the fix.

    Parameters
    ----------
    where : str
        The input at fault: a file path, ``path:line``, an option name (``--res``) ...
    problem : str
        What is wrong, in one sentence.
    fix : str
        What to do about it, in one sentence.
    """

    def __init__(self, where: str, problem: str, fix: str):
        self.where, self.problem, self.fix = str(where), problem.rstrip("."), fix.rstrip(".")
        super().__init__(f"{self.where}: {self.problem}. Fix: {self.fix}.")

    def __reduce__(self):
        # Pickled by state, not by __init__'s arguments: a UserError raised in a Dask task (or any other
        # process) reaches the client as itself, subclasses and their extra fields included.
        return (_restore, (type(self), self.args, self.__dict__))


def _restore(cls, args, state):
    """Rebuild a pickled :class:`UserError` (see ``UserError.__reduce__``)."""
    error = Exception.__new__(cls)
    error.args = args
    error.__dict__.update(state)
    return error


def interrupt_cause(exc: BaseException) -> KeyboardInterrupt | None:
    """The ``KeyboardInterrupt`` (Ctrl-C, or the CLI's SIGTERM) behind ``exc``, or None.

    A signal that arrives while Dr.Jit traces a loop body in Python (``dr.while_loop``, Mitsuba's integrators)
    reaches the caller as a ``RuntimeError`` ("dr.while_loop(): encountered an exception") whose cause is the
    interrupt; whoever handles interrupts looks through such wrappers with this."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return exc
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return None
