"""Output files that are never half-written, never left as temporaries and never replaced without being asked.

Every writer here stages its content in a temporary file beside the target (same folder, so the rename is
atomic), removes that temporary on any error (disk full, permission, an exception in the writer) and renames it
into place only once everything is written.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import re
import signal
import tempfile
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Sequence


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



@contextlib.contextmanager
def signals_held() -> Iterator[None]:
    """SIGINT / SIGTERM wait while the block runs (a checkpoint being written): a second Ctrl-C, which stops a
    training at once, then arrives after the save instead of losing it. POSIX; elsewhere a no-op."""
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)  # a signal held back is delivered now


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


def file_in_the_way(folder: Path) -> Path | None:
    """The first of `folder` and its parents that exists and is not a folder (it would make mkdir fail), or None."""
    return next((p for p in [folder, *folder.parents] if p.exists() and not p.is_dir()), None)


def check_writable_folder(folder: Path, what: str) -> None:
    """Create `folder` if needed and prove that a file can be created in it (before a long run, not after).

    A real test file rather than os.access: access() says yes to root even on a read-only mount."""
    blocker = file_in_the_way(folder)
    if blocker is not None:
        raise NotADirectoryError(f"{what}: {blocker} is a file, not a folder")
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


# ---------------------------------------------------------------------------------------------------- locks
# Two processes writing the same run folder or the same out= file both believed they owned it (issue 30): the
# second one's files silently replaced the first's. A lock is a file holding its owner's pid, locked with flock:
# the kernel releases an flock when its process dies (SIGKILL included), so a lock file nobody holds is stale,
# whatever pid it names, and is taken over with one line saying so.
LOCK_NAME = ".lock"


class LockHeld(RuntimeError):
    """Another live process holds the lock; the message names the path and the process."""


class FileLock:
    """An exclusive, non-blocking lock on `path` (a lock file), released by release() or at process exit."""

    def __init__(self, path: str | os.PathLike, what: str, say: Callable[[str], None] | None = None):
        self.path, self.what, self._say = Path(path), what, say or (lambda message: None)
        self._fd: int | None = None

    def acquire(self) -> "FileLock":
        import fcntl

        self.path.parent.mkdir(parents=True, exist_ok=True)
        for _ in range(5):  # retried only when the file was replaced between open and flock
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                owner = _read_pid(fd)
                os.close(fd)
                raise LockHeld(f"{self.what} is in use by another process ({f'pid {owner}' if owner else 'pid unknown'}"
                               f", lock file {self.path}): wait for it to finish, or choose another one") from None
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if not same:  # its holder released (unlinked) it meanwhile: lock the new file instead
                os.close(fd)
                continue
            stale = _read_pid(fd)
            if stale and stale != os.getpid():
                self._say(f"cleared a stale lock of process {stale} (no longer running) on {self.what}")
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
            self._fd = fd
            import atexit

            atexit.register(self.release)
            return self
        raise LockHeld(f"could not lock {self.path}: it keeps being replaced by another process")

    def release(self) -> None:
        if self._fd is None:
            return
        try:
            self.path.unlink(missing_ok=True)  # unlinked while still locked: nobody can take a file being removed
        finally:
            os.close(self._fd)  # closing releases the flock
            self._fd = None

    def __enter__(self) -> "FileLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def _read_pid(fd: int) -> int | None:
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        text = os.read(fd, 64).decode(errors="replace").strip()
        return int(text) if text.isdigit() else None
    except OSError:
        return None


def lock_path_for(target: str | os.PathLike) -> Path:
    """The lock file of an output file: beside it, `<name>.lock`."""
    target = Path(target)
    return target.with_name(f"{target.name}.lock")


# ---------------------------------------------------------------------------------------------------- hydra's folders
def hydra_output_dir() -> Path | None:
    """The running hydra job's output folder, or None outside a hydra app."""
    try:
        from hydra.core.hydra_config import HydraConfig

        return Path(HydraConfig.get().runtime.output_dir)
    except (ImportError, ValueError):
        return None


def discard_if_empty(folder: Path | None) -> None:
    """Remove a folder that holds nothing but empty log files (what hydra creates before train runs), and
    hydra's default folders above it (outputs/<date>/) when they are left empty too."""
    if folder is None or not folder.is_dir():
        return
    entries = list(folder.iterdir())
    if any(not (e.is_file() and not e.is_symlink() and e.suffix == ".log" and e.stat().st_size == 0)
           for e in entries):
        return
    for handler in list(logging.getLogger().handlers):  # hydra's file handler keeps the log open
        if isinstance(handler, logging.FileHandler) and same_path(Path(handler.baseFilename).parent, folder):
            logging.getLogger().removeHandler(handler)
            handler.close()
    for entry in entries:
        entry.unlink()
    folder.rmdir()
    # hydra's default folders above it (outputs/<date>/, outputs/<command>/) when they are left empty too
    parent = folder.parent
    while "outputs" in parent.parts and parent.is_dir() and not any(parent.iterdir()):
        parent.rmdir()
        if parent.name == "outputs":
            break
        parent = parent.parent


def same_path(a: Path, b: Path) -> bool:
    """The same place, as absolute paths (without resolving links)."""
    return os.path.abspath(a) == os.path.abspath(b)


def discard_hydra_folder() -> None:
    """At a command's end: hydra's folder of this job (outputs/<command>/<time>/) if it holds nothing but empty
    logs (evaluate, compare and replay print; they write their results where out= / out_dir= say)."""
    try:
        discard_if_empty(hydra_output_dir())
    except OSError:
        pass
