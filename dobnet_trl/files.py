"""Output files that are never half-written, never left as temporaries and never replaced without being asked.

Every writer here stages its content in a temporary file beside the target (same folder, so the rename is
atomic), removes that temporary on any error (disk full, permission, an exception in the writer) and renames it
into place only once everything is written.
"""

from __future__ import annotations

import json
import os
import re
import tempfile
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence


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


def write_atomic(path: str | os.PathLike, write: Callable[[Path], None],
                 before_rename: Callable[[Path], None] | None = None) -> None:
    """One file, written through a staging file. `before_rename(tmp)` runs between the write and the rename (a
    test hook: a kill there must leave only a temporary that the next writer removes)."""
    path = Path(path)
    tmp = stage(path, write)
    if before_rename is not None:
        try:
            before_rename(tmp)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
    commit([(tmp, path)])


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


# ---------------------------------------------------------------------------------------------------- stale temporaries
# A SIGKILL between the write and the rename leaves `NAME.tmp<pid>` behind; nothing else removes it, so the next
# writer of the same folder (a resumed run, the same evaluation again) calls `remove_stale_temporaries` first. Only
# this writer's exact pattern is matched, and a temporary whose process is still alive is left alone.
TMP_MARK = ".tmp"


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return False  # our own leftover (an earlier in-process write that raised): we are not writing it now
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # someone else's live process
    return True


def stale_temporaries(folder: Path, name_pattern: str, names: Iterable[str] | None = None) -> list[Path]:
    """Temporaries `<name>.tmp<pid>` in folder whose writer is gone. `name_pattern`: a regular expression that the
    whole <name> must match (e.g. r"checkpoint_\\d{12}\\.pt|final\\.pt"); or `names`: the exact names."""
    folder = Path(folder)
    names = list(names) if names is not None else None
    if not folder.is_dir() or (names is not None and not names) or (names is None and not name_pattern):
        return []
    base = "|".join(re.escape(n) for n in names) if names is not None else name_pattern
    regex = re.compile(rf"(?:{base}){re.escape(TMP_MARK)}(\d+)")
    found = []
    for entry in sorted(folder.iterdir()):
        match = regex.fullmatch(entry.name)
        if match and entry.is_file() and not entry.is_symlink() and not _pid_alive(int(match.group(1))):
            found.append(entry)
    return found


def remove_stale_temporaries(folder: Path, name_pattern: str = "", names: Iterable[str] | None = None) -> list[Path]:
    """Delete stale_temporaries(...) and return what was removed (the caller prints one line about it)."""
    removed = []
    for path in stale_temporaries(folder, name_pattern, names):
        try:
            path.unlink()
        except FileNotFoundError:  # removed meanwhile by someone else: fine
            continue
        removed.append(path)
    return removed
