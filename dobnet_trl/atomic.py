"""Atomic file writes (write NAME.tmp<pid>, then rename) and the removal of the temporaries a killed writer left.

A SIGKILL between the write and the rename leaves `NAME.tmp<pid>` behind; nothing else removes it, so the next
writer of the same folder (a resumed run, the same evaluation again) calls `remove_stale_temporaries` first. Only
this writer's exact pattern is matched, and a temporary whose process is still alive (another writer in the same
folder, e.g. parallel evaluations) is left alone.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Callable, Iterable

TMP_MARK = ".tmp"


def temp_path(path: Path) -> Path:
    """The temporary name a write of `path` by this process goes through: NAME.tmp<pid>."""
    return path.with_name(f"{path.name}{TMP_MARK}{os.getpid()}")


def write_atomic(path: Path, write: Callable[[Path], None], before_rename: Callable[[Path], None] | None = None) -> None:
    """write(tmp) then rename tmp -> path; a reader never sees a half-written `path`. On an exception (including
    KeyboardInterrupt) the temporary is removed; only SIGKILL (or a power cut) can leave one behind."""
    tmp = temp_path(path)
    try:
        write(tmp)
        if before_rename is not None:
            before_rename(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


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
