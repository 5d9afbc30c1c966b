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
