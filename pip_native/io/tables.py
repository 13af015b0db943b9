"""Reading delimited text tables with pandas, turning every problem into a :class:`FormatError` that names the file,
the line and the column.

pandas does all the parsing; this module only sniffs the first line (to tell a header from data and commas from
whitespace), checks the columns, and on failure finds the offending line again to say what is wrong with it.
"""

from __future__ import annotations

import bz2
import errno
import gzip
import io
import lzma
import os
import re
import warnings
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np
import pandas as pd

from .._hash import file_sha256
from ..errors import DataWarning, FormatError

__all__ = [
    "existing_file",
    "refuse_duplicates",
    "open_text",
    "first_line",
    "raw_line",
    "split_fields",
    "looks_numeric",
    "stem",
    "Layout",
    "read_table",
    "match_columns",
]

_COMPRESSED = {".gz": gzip.open, ".bz2": bz2.open, ".xz": lzma.open}
#: rows per chunk pandas hands back; bounds the memory of a multi-gigabyte portal export
CHUNK_ROWS = 1_000_000


def existing_file(path) -> Path:
    """The path as a Path; FileNotFoundError naming it when it does not exist, FormatError when it is a folder."""
    p = Path(os.fspath(path))
    if not p.exists():
        raise FileNotFoundError(errno.ENOENT, "no such file", str(p))
    if p.is_dir():
        raise FormatError(p, "is a folder, not a data file")
    return p


def refuse_duplicates(paths) -> None:
    """FormatError when one file is given twice: the same path (after resolving links and ``..``) or two paths with
    the same content (same size and sha256; only files of equal size are hashed, so distinct inputs cost a stat
    each). The same data read twice would be counted twice: duplicated samples, and with them a test set that
    overlaps itself and weighs those vehicles double. (A file and a compressed copy of it are not recognised.)"""
    seen, by_size = {}, {}
    for p in paths:
        p = Path(os.fspath(p))
        key = p.resolve()
        if key in seen:
            raise FormatError(p, f"is given twice (also as {seen[key]}); each input file may be given once")
        seen[key] = p
        try:
            by_size.setdefault(p.stat().st_size, []).append(p)
        except OSError:
            continue  # a missing file is reported by its reader
    for group in by_size.values():
        if len(group) < 2:
            continue
        digests = {}
        for p in group:
            try:
                d = file_sha256(p)
            except OSError:
                continue
            if d in digests:
                raise FormatError(
                    p,
                    f"has the same content as {digests[d]} (sha256 {d[:16]}...): the same data "
                    f"given twice would be counted twice; give each input once",
                )
            digests[d] = p


def open_text(path: Path):
    """A text stream over the file, decompressing .gz, .bz2, .xz and single-member .zip files; a UTF-8 byte order
    mark at its start is dropped (pandas drops it as well), so the first line reads as written."""
    suffix = path.suffix.lower()
    if suffix in _COMPRESSED:
        return _COMPRESSED[suffix](path, "rt", encoding="utf-8-sig", errors="replace", newline="")
    if suffix == ".zip":
        with zipfile.ZipFile(path) as z:
            names = [n for n in z.namelist() if not n.endswith("/")]
            if len(names) != 1:
                raise FormatError(path, f"a .zip must hold exactly one file; it holds {len(names)}")
            data = z.read(names[0])
        return io.TextIOWrapper(io.BytesIO(data), encoding="utf-8-sig", errors="replace", newline="")
    return open(path, "rt", encoding="utf-8-sig", errors="replace", newline="")


def stem(path: Path) -> str:
    """The file name without its data and compression suffixes: ``trajectories-0750am-0805am``."""
    name = path.name
    for suffixes in (tuple(_COMPRESSED) + (".zip",), (".txt", ".csv", ".tsv")):
        for s in suffixes:
            if name.lower().endswith(s):
                name = name[: -len(s)]
                break
    return name


def first_line(path: Path) -> str:
    """The first line of the file without its line break; FormatError if the file is empty or starts blank."""
    try:
        with open_text(path) as f:
            line = f.readline()
            if not line.strip():
                rest = f.read(1 << 16)
                if not line and not rest or not (line + rest).strip():
                    raise FormatError(path, "the file is empty")
                raise FormatError(path, "the first line is blank (expected a header or a data row)", line=1)
    except (OSError, EOFError, zipfile.BadZipFile, lzma.LZMAError) as exc:
        if isinstance(exc, FileNotFoundError):
            raise
        raise FormatError(path, f"cannot be read: {exc}") from None
    return line.rstrip("\r\n")


def raw_line(path: Path, lineno: int) -> "str | None":
    """Line ``lineno`` (1-based) of the file, for error messages only; None past the end."""
    with open_text(path) as f:
        for i, line in enumerate(f, 1):
            if i == lineno:
                return line.rstrip("\r\n")
    return None


def split_fields(line: str, sep: "str | None") -> list:
    """The fields of one line as the table's separator splits them (None = runs of whitespace)."""
    return line.split() if sep is None else line.split(sep)


def looks_numeric(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def match_columns(path: Path, found: Sequence[str], expected: Sequence[str], what: str) -> dict:
    """Map the header's names onto the expected ones, ignoring case; FormatError listing missing and extra columns.

    Returns {name as in the file: expected name}.
    """
    by_key = {e.lower(): e for e in expected}
    mapping, extra, seen = {}, [], {}
    for name in found:
        key = str(name).strip().lower()
        if key in by_key and key not in seen:
            mapping[name] = by_key[key]
            seen[key] = name
        else:
            extra.append(str(name))
    missing = [e for e in expected if e.lower() not in seen]
    if missing or extra:
        parts = []
        if missing:
            parts.append(f"missing column{'s' if len(missing) > 1 else ''} {', '.join(missing)}")
        if extra:
            parts.append(f"unexpected column{'s' if len(extra) > 1 else ''} {', '.join(extra)}")
        raise FormatError(
            path,
            f"{' and '.join(parts)} in the header; {what} has the {len(expected)} columns {', '.join(expected)}",
            line=1,
        )
    return mapping


@dataclass(frozen=True)
class Layout:
    """How a table is laid out: its columns, whether line 1 is a header, the separator (None = whitespace)."""

    columns: tuple
    header: bool
    sep: "str | None"
    text: tuple = ()  #: columns read as text; every other column must hold numbers
    required: tuple = ()  #: columns that may hold no missing value (others may be empty)
    integer: tuple = ()  #: columns whose values must be whole numbers
    what: str = "the file"  #: the format's name, for messages


_INT64_MAX = int(np.iinfo(np.int64).max)
_EXACT_FLOAT_INT = float(2**53)
_EXPECTED = re.compile(r"Expected (\d+) fields in line (\d+), saw (\d+)")


def read_table(path: Path, layout: Layout, chunk_rows: "int | None" = None) -> Iterator[pd.DataFrame]:
    """The file's rows in chunks, columns named as ``layout.columns``, a ``_line`` column holding each row's line
    number in the file; blank lines dropped. Every value is checked: numbers where numbers belong, no missing value
    in a required column, whole numbers in integer columns. Any problem raises FormatError naming file, line and
    column.
    """
    header_lines = 1 if layout.header else 0
    names = None
    rename = None
    if layout.header:
        try:
            head = pd.read_csv(path, sep=layout.sep if layout.sep else r"\s+", nrows=0, index_col=False)
        except (pd.errors.ParserError, ValueError, UnicodeDecodeError) as exc:
            raise FormatError(path, f"the header cannot be read: {exc}", line=1) from None
        rename = match_columns(path, list(head.columns), layout.columns, layout.what)
        text_in_file = {k: str for k, v in rename.items() if v in layout.text}
    else:
        names = list(layout.columns)
        text_in_file = {c: str for c in layout.text}
    kwargs = dict(
        sep=layout.sep if layout.sep else r"\s+",
        header=0 if layout.header else None,
        names=names,
        index_col=False,
        skip_blank_lines=False,
        dtype=text_in_file or None,
        chunksize=chunk_rows or CHUNK_ROWS,
        engine="c",
    )
    n_fields = len(layout.columns)
    last = 0
    try:
        with pd.read_csv(path, **kwargs) as reader:
            for chunk in reader:
                if rename is not None:
                    chunk = chunk.rename(columns=rename)
                chunk["_line"] = chunk.index.to_numpy(dtype=np.int64) + 1 + header_lines
                blank = chunk[list(layout.columns)].isna().all(axis=1).to_numpy()
                if blank.any():
                    chunk = chunk[~blank]
                last = int(chunk["_line"].iat[-1]) if len(chunk) else last
                yield _checked(path, chunk, layout, n_fields)
        _warn_if_cut(path, last)
    except pd.errors.EmptyDataError:
        raise FormatError(path, "the file is empty") from None
    except pd.errors.ParserError as exc:
        m = _EXPECTED.search(str(exc))
        if m:
            want, line, saw = (int(g) for g in m.groups())
            raise FormatError(path, f"has {saw} fields; {layout.what} has {want}", line=line) from None
        raise FormatError(path, f"cannot be parsed: {exc}") from None
    except UnicodeDecodeError as exc:
        raise FormatError(path, f"is not a text file ({exc.reason} at byte {exc.start})") from None
    except (OSError, EOFError, zipfile.BadZipFile, lzma.LZMAError) as exc:
        raise FormatError(path, f"cannot be read: {exc}") from None


def _checked(path: Path, chunk: pd.DataFrame, layout: Layout, n_fields: int) -> pd.DataFrame:
    lines = chunk["_line"].to_numpy()
    for col in layout.columns:
        if col in layout.text:
            continue
        s = chunk[col]
        if s.dtype.kind == "b":  # pandas read True/False words
            raise FormatError(path, f"{str(s.iloc[0])!r} is not a number", line=int(lines[0]), column=col)
        if s.dtype.kind not in "fiu":
            num = pd.to_numeric(s, errors="coerce")
            bad = (num.isna() & s.notna()).to_numpy()
            if bad.any():
                i = int(np.argmax(bad))
                raise FormatError(path, f"{str(s.iloc[i])!r} is not a number", line=int(lines[i]), column=col)
            chunk[col] = num.astype(np.float64)
    for col in layout.required:
        s = chunk[col]
        missing = s.isna().to_numpy()
        if missing.any():
            i = int(np.argmax(missing))
            line = int(lines[i])
            text = raw_line(path, line)
            last = " (the last line: is the file truncated?)" if _is_last_line(path, line) else ""
            if text is not None:
                n = len(split_fields(text.strip() if layout.sep is None else text, layout.sep))
                if n < n_fields:
                    raise FormatError(path, f"has {n} fields; {layout.what} has {n_fields}{last}", line=line)
            raise FormatError(path, f"missing value (empty or NaN){last}", line=line, column=col)
        if col not in layout.text:
            v = s.to_numpy(dtype=np.float64)
            inf = ~np.isfinite(v)
            if inf.any():
                i = int(np.argmax(inf))
                raise FormatError(path, f"non-finite value {v[i]}", line=int(lines[i]), column=col)
    for col in layout.integer:
        s = chunk[col]
        if s.dtype.kind == "u" and s.size and int(s.max()) > _INT64_MAX:  # pandas reads 2**63 ... 2**64 - 1 as uint64
            i = int(np.argmax(s.to_numpy() > _INT64_MAX))
            raise FormatError(
                path, f"{int(s.iloc[i])} is outside the range of 64-bit integers", line=int(lines[i]), column=col
            )
        if s.dtype.kind in "iu":
            continue  # read exactly
        v = s.to_numpy(dtype=np.float64)
        frac = np.isfinite(v) & (v != np.round(v))
        if frac.any():
            i = int(np.argmax(frac))
            raise FormatError(path, f"{float(v[i])!r} is not a whole number", line=int(lines[i]), column=col)
        # a column read as floats (a value written 1.0, a missing value, a number beyond int64) holds whole
        # numbers exactly only up to 2**53: larger ones would be rounded (two ids merged) or wrap when cast
        big = np.abs(v) > _EXACT_FLOAT_INT
        if big.any():
            i = int(np.argmax(big))
            raise FormatError(
                path,
                f"{float(v[i]):.17g} is too large to be read exactly as a whole number "
                f"(|value| > 2**53 in a column that also holds decimals or missing values, "
                f"or beyond the 64-bit range)",
                line=int(lines[i]),
                column=col,
            )
    return chunk


def _warn_if_cut(path: Path, last_line: int) -> None:
    """A DataWarning when an uncompressed file does not end with a line break: its last line may have been cut in
    the middle of its last number, which still reads as a (wrong) number. (Compressed files are not checked: it
    would take a second pass through them.)"""
    if not last_line or path.suffix.lower() in tuple(_COMPRESSED) + (".zip",):
        return
    with open(path, "rb") as f:
        f.seek(0, os.SEEK_END)
        if f.tell() == 0:
            return
        f.seek(-1, os.SEEK_END)
        end = f.read(1)
    if end not in (b"\n", b"\r"):
        warnings.warn(
            DataWarning(
                f"{path}, line {last_line}: the file does not end with a line break, so its last "
                f"line may be cut short (a truncated copy?); it is read as it is"
            ),
            stacklevel=3,
        )


def _is_last_line(path: Path, line: int) -> bool:
    with open_text(path) as f:
        last = 0
        for i, text in enumerate(f, 1):
            if text.strip():
                last = i
    return line == last
