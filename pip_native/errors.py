"""The one exception the readers raise for bad input, its message layout, and the warning for suspicious data."""

from __future__ import annotations

import os

__all__ = ["FormatError", "DataWarning"]


class FormatError(ValueError):
    """A raw data file is not what its format says: wrong columns, a value that is not a number, a missing value,
    a duplicate row, an inconsistent pair of files...

    The message reads ``<file>, line <n>, column '<c>', vehicle <v>: <problem>`` (the parts that apply), and the
    parts are kept as attributes: ``path``, ``line`` (1-based line of the file, header included), ``column``,
    ``vehicle`` and ``problem``.
    """

    def __init__(self, path, problem: str, *, line: "int | None" = None, column: "str | None" = None,
                 vehicle: "int | None" = None):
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


def _rebuild(path, problem, line, column, vehicle):
    return FormatError(path, problem, line=line, column=column, vehicle=vehicle)
