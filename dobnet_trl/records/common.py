"""Shared pieces of the record converters: constants, the error type, reading text, warnings."""

from __future__ import annotations

import sys
from pathlib import Path

from dobnet_trl import files


GRAVITY = 9.80665  # [m/s^2]
OUTPUT_COLUMNS = ("time_s", "fx_N", "fy_N", "fz_N")
DEFAULT_ENV_CONFIG = Path(__file__).resolve().parents[2] / "conf" / "env" / "auv.yaml"
WINDOW_STEPS = 200  # one episode: 200 steps of 0.05 s


class ConvertError(ValueError):
    """Unusable input or output; the message names the file (and the row where there is one)."""


# Resampling a record longer than this (20 M samples: 11.6 days at 0.05 s, 7 days at 32 Hz, ~0.5 GB of float64
# per array) is refused: a time column in the wrong unit (ms read as s) would otherwise ask for gigabytes.
MAX_RESAMPLED_SAMPLES = 20_000_000
# Time steps longer than this many median sample intervals are gaps in the record; they are bridged by linear
# interpolation, with a warning.
GAP_INTERVALS = 10.0


def read_text(path: Path, what: str) -> str:
    try:
        return files.read_text(path)
    except ValueError as err:
        raise ConvertError(f"{what} {path}: {err}") from None
    except OSError as err:
        raise ConvertError(f"{what} {path}: cannot read it: {err.strerror or err}") from None


def warn(message: str) -> None:
    print(f"warning: {message}", file=sys.stderr)
