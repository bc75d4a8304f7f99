"""Output files that are never half-written, never left as temporaries and never replaced without being asked.

Every writer here stages its content in a temporary file beside the target (same folder, so the rename is
atomic), removes that temporary on any error (disk full, permission, an exception in the writer) and renames it
into place only once everything is written.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any, Callable, Sequence


def temp_path(path: Path) -> Path:
    """The staging name of `path`: beside it, named after it and this process."""
    return path.with_name(f"{path.name}.tmp{os.getpid()}")


def stage(path: str | os.PathLike, write: Callable[[Path], None]) -> Path:
    """Run write(tmp) on the staging file of `path` and return tmp; on any error tmp is removed first."""
    tmp = temp_path(Path(path))
    try:
        write(tmp)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return tmp


def commit(staged: Sequence[tuple[Path, Path]]) -> None:
    """Rename each staged (tmp, target) into place, in order; if one rename fails, the temporaries not yet
    renamed are removed (the targets already renamed stay: they are complete files)."""
    try:
        for tmp, target in staged:
            os.replace(tmp, target)
    except BaseException:
        for tmp, _ in staged:
            tmp.unlink(missing_ok=True)
        raise


def write_atomic(path: str | os.PathLike, write: Callable[[Path], None]) -> None:
    """One file, written through a staging file."""
    path = Path(path)
    commit([(stage(path, write), path)])


def text_writer(text: str) -> Callable[[Path], None]:
    return lambda tmp: tmp.write_text(text)


def json_writer(content: Any) -> Callable[[Path], None]:
    # serialise first: an unserialisable value fails before any file is opened
    return text_writer(json.dumps(content, indent=2, sort_keys=True))


def npz_writer(arrays: dict[str, Any]) -> Callable[[Path], None]:
    import numpy as np

    def write(tmp: Path) -> None:
        with tmp.open("wb") as handle:  # a file object: numpy would append ".npz" to a bare name
            np.savez_compressed(handle, **arrays)

    return write


def check_writable_folder(folder: Path, what: str) -> None:
    """Create `folder` if needed and prove that a file can be created in it (before a long run, not after).

    A real test file rather than os.access: access() says yes to root even on a read-only mount."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".write-test-"):
            pass
    except OSError as err:
        raise PermissionError(f"{what}: cannot write in folder {folder}: {err.strerror or err}") from None


def read_text(path: Path) -> str:
    """A text input file as str: UTF-8 with or without a byte-order mark (spreadsheet exports add one), or UTF-16
    with its BOM. Raises ValueError, saying why, for anything else (a binary file, another encoding)."""
    data = path.read_bytes()
    if data.startswith((b"\xff\xfe", b"\xfe\xff")):
        try:
            return data.decode("utf-16")
        except UnicodeDecodeError:
            raise ValueError("starts with a UTF-16 byte-order mark but is not UTF-16 text") from None
    if b"\x00" in data:
        raise ValueError("is a binary file (it contains NUL bytes), not a text/CSV file")
    try:
        return data.decode("utf-8-sig")  # -sig: a leading BOM is dropped, not glued to the first header name
    except UnicodeDecodeError as err:
        raise ValueError(f"is not UTF-8 text (byte {err.start}: {data[err.start:err.start + 1]!r}); binary, or "
                         "another encoding: save it as UTF-8 CSV") from None
