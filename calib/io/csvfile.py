"""Reading CSV files with a checked header: one reader for every CSV the project takes
(correspondences, tracks, generic correspondences)."""
from __future__ import annotations

import csv
import io

from calib.errors import InputError

__all__ = ["read_text", "csv_rows"]


def read_text(path, what: str) -> str:
    """The UTF-8 text of a file; InputError naming `what` when it cannot be read."""
    try:
        with open(path, newline="", encoding="utf-8") as f:
            return f.read()
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"cannot read {what} {path}: {getattr(e, 'strerror', None) or e}") from None


def csv_rows(text: str, name: str, required: tuple[str, ...], optional: tuple[str, ...] = ()):
    """Rows of a CSV text with a checked header: a list of (line number, {column: stripped text}).

    InputError for an empty file, missing, unexpected or repeated columns, rows with the wrong
    number of fields, or no data rows; blank lines are skipped."""
    reader = csv.reader(io.StringIO(text))
    try:
        header = [h.strip() for h in next(reader)]
    except StopIteration:
        raise InputError(f"{name} is empty") from None
    missing = [c for c in required if c not in header]
    extra = [c for c in header if c not in required + optional]
    if missing or extra or len(set(header)) != len(header):
        what = "; ".join(filter(None, [missing and f"missing column(s) {', '.join(missing)}",
                                       extra and f"unexpected column(s) {', '.join(extra)}",
                                       len(set(header)) != len(header) and "repeated column names"]))
        expected = ",".join(required) + "".join(f"[,{c}]" for c in optional)
        raise InputError(f"{name}: bad header ({what}); expected {expected}")
    rows = []
    for lineno, row in enumerate(reader, start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(header):
            raise InputError(f"{name} line {lineno}: {len(row)} fields, the header has {len(header)}")
        rows.append((lineno, {c: v.strip() for c, v in zip(header, row)}))
    if not rows:
        raise InputError(f"{name} has no data rows")
    return rows
