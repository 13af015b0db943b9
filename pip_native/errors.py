"""The exceptions and warnings pip_native raises on purpose, in one module that imports nothing of the package.

Every layer raises from here (a lower one never imports a higher one for its error class); the modules that own
an error re-export it where users know it: ``pip_native.io.FormatError``, ``pip_native.data.format.DatasetError``,
``pip_native.training.RunError``, ``pip_native.cli.UserError``.

- :class:`UserError`: a problem the user can fix that is no ValueError (a missing tool, an option combination);
- :class:`FormatError`: a raw data file that is not what its format says (the readers, :mod:`pip_native.io`);
- :class:`DatasetError`: a preprocessed dataset directory that is not what its manifest says;
- :class:`RunError`: a training or evaluation run that cannot start as asked;
- :class:`DataWarning`, :class:`RunWarning`: suspicious data used as given, a run that goes ahead with a note.

The command line prints each of them (and any ValueError with a message) as one line, exit status 2.
"""

from __future__ import annotations

import os

__all__ = ["UserError", "FormatError", "DatasetError", "RunError", "DataWarning", "RunWarning"]


class UserError(Exception):
    """A problem the user can fix (wrong path, wrong format, missing extra): printed without a traceback."""


class FormatError(ValueError):
    """A raw data file is not what its format says: wrong columns, a value that is not a number, a missing value,
    a duplicate row, an inconsistent pair of files...

    The message reads ``<file>, line <n>, column '<c>', vehicle <v>: <problem>`` (the parts that apply), and the
    parts are kept as attributes: ``path``, ``line`` (1-based line of the file, header included), ``column``,
    ``vehicle`` and ``problem``.
    """

    def __init__(
        self,
        path,
        problem: str,
        *,
        line: "int | None" = None,
        column: "str | None" = None,
        vehicle: "int | None" = None,
    ):
        self.path = None if path is None else os.fspath(path)
        self.problem = problem
        self.line = None if line is None else int(line)
        self.column = column
        self.vehicle = None if vehicle is None else int(vehicle)
        where = [self.path if self.path is not None else "<input>"]
        if self.line is not None:
            where.append(f"line {self.line}")
        if self.column is not None:
            where.append(f"column {self.column!r}")
        if self.vehicle is not None:
            where.append(f"vehicle {self.vehicle}")
        super().__init__(f"{', '.join(where)}: {problem}")

    def __reduce__(self):  # picklable across processes despite the keyword-only arguments
        return (_rebuild, (self.path, self.problem, self.line, self.column, self.vehicle))


class DataWarning(UserWarning):
    """Values that are implausible but do not make the results wrong (a speed over 100 m/s, a jump between two
    samples of one vehicle): the data are used as given, and the warning says how many rows, in which file and
    column, with the first of them."""


class DatasetError(ValueError):
    """A dataset directory that is not what its manifest says, or a manifest that is malformed: the message names
    the file and the field or array."""


class RunError(ValueError):
    """A run that cannot start as asked (no dataset, an existing run, a resume with other options, no CUDA):
    the user can fix it; the command line prints it without a traceback."""


class RunWarning(UserWarning):
    """Something the user should know about a run that still goes ahead (no validation split, a restart)."""


def _rebuild(path, problem, line, column, vehicle):
    return FormatError(path, problem, line=line, column=column, vehicle=vehicle)
