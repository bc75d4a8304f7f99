"""Generic CSV input of the converters: named columns, time checks, uniform resampling."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from dobnet_trl.records.common import ConvertError, MAX_RESAMPLED_SAMPLES, read_text


def read_columns(path: str | Path, columns: Sequence[str], delimiter: str = ",", what: str = "record") -> dict[str, np.ndarray]:
    """Read the named numeric columns of a delimited text file with a header row; every error names the file
    and the 1-based line (header = line 1 after any leading blank lines)."""
    path = Path(path)
    if not path.is_file():
        raise ConvertError(f"{what} {path}: file not found")
    text = read_text(path, what)
    if delimiter in ("whitespace", "ws"):
        reader: Iterable[list[str]] = (line.split() for line in text.splitlines())
    else:
        reader = csv.reader(io.StringIO(text, newline=""), delimiter=delimiter)
    line_no = 0
    header: list[str] | None = None
    for row in reader:
        line_no += 1
        if row and any(f.strip() for f in row):
            header = [h.strip() for h in row]
            break
    if header is None:
        raise ConvertError(f"{what} {path}: the file is empty")
    missing = [c for c in columns if c not in header]
    if missing:
        raise ConvertError(f"{what} {path}: missing column(s) {missing}; the header (line {line_no}) has {header}")
    idx = [header.index(c) for c in columns]
    rows: list[list[float]] = []
    lines: list[int] = []
    for row in reader:
        line_no += 1
        if not row or all(not f.strip() for f in row):
            continue
        try:
            values = [float(row[i]) for i in idx]
        except IndexError:
            raise ConvertError(f"{what} {path}, row {line_no}: only {len(row)} fields, the header has {len(header)}") from None
        except ValueError:
            raise ConvertError(f"{what} {path}, row {line_no}: cannot read {[row[i] for i in idx]} as numbers") from None
        bad = [c for c, v in zip(columns, values) if not math.isfinite(v)]
        if bad:
            raise ConvertError(f"{what} {path}, row {line_no}: NaN or infinite value in column(s) {bad}")
        rows.append(values)
        lines.append(line_no)
    if len(rows) < 2:
        raise ConvertError(f"{what} {path}: needs at least two data rows, found {len(rows)}")
    data = np.asarray(rows)
    out = {c: data[:, j] for j, c in enumerate(columns)}
    out["_line"] = np.asarray(lines)
    return out


def check_time(path: str | Path, time: np.ndarray, lines: np.ndarray, what: str = "record") -> None:
    step = np.diff(time)
    bad = np.flatnonzero(step <= 0)
    if bad.size:
        j = int(bad[0]) + 1
        raise ConvertError(
            f"{what} {path}, row {int(lines[j])}: time {time[j]} is not greater than the previous {time[j - 1]} "
            "(time must increase strictly)"
        )


def uniform_resample(time: np.ndarray, values: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Linear interpolation onto t0 + i dt (the inputs here are band-limited or already uniform)."""
    n = int(math.floor((time[-1] - time[0]) / dt + 1e-9)) + 1
    if n > MAX_RESAMPLED_SAMPLES:
        raise ConvertError(
            f"the record spans {time[-1] - time[0]:.6g} s, which is {n:,} samples of {dt:g} s (limit "
            f"{MAX_RESAMPLED_SAMPLES:,}): check the time unit (--time-scale) or cut the record")
    grid = time[0] + np.arange(n) * dt
    return grid, np.stack([np.interp(grid, time, values[:, j]) for j in range(values.shape[1])], axis=1)
