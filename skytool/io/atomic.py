"""Atomic file creation: write to a temporary file in the target folder, then rename."""

from __future__ import annotations

import contextlib
import os
import re
import secrets
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from skytool.errors import SkytoolError


def _umask() -> int:
    """The process's umask (read by setting it and putting it back)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


#: The temporary files of skytool's writes are named ``.<target>.skytool<pid>.<random>.tmp<suffix>``.
TMP_TAG = "skytool"
_TMP = re.compile(rf"^\..+\.{TMP_TAG}(\d+)\.[^.]+\.tmp(\.[^.]*)?$")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clean_stale(folder: Path) -> list[Path]:
    """Remove the temporary files that a killed skytool (SIGKILL, a power cut) left in ``folder``: those
    whose writing process is gone. Another process's file in the making is left alone."""
    removed: list[Path] = []
    try:
        names = os.listdir(folder)
    except OSError:
        return removed
    for name in names:
        m = _TMP.match(name)
        if m and int(m.group(1)) != os.getpid() and not _alive(int(m.group(1))):
            with contextlib.suppress(OSError):
                (folder / name).unlink()
                removed.append(folder / name)
    return removed


def check_output_folder(path: str | os.PathLike[str], option: str = "output") -> Path:
    """The folder ``path`` is to be written in, which must exist and be writable; it is never created."""
    target = Path(path)
    folder = target.parent if str(target.parent) else Path(".")
    if not folder.is_dir():
        raise SkytoolError(f"{target}: folder {folder} does not exist (create it first)")
    if target.is_dir():
        raise SkytoolError(f"{target}: is a folder; give a file name")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise SkytoolError(f"{target}: folder {folder} is not writable")
    return folder


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` that keeps its suffix; rename it on success.

    The temporary file lives in the same folder, so the final ``os.replace`` is atomic: a reader never
    sees a half-written artefact. On any exception the temporary file is removed and the target is left
    untouched. The file gets the mode an ordinary ``open`` would give it (0666 less the umask), not the
    0600 of a temporary file.
    """
    target = Path(path)
    folder = check_output_folder(target)
    clean_stale(folder)
    # The name is chosen before the file is made, so that the cleanup below always knows it: a SIGTERM
    # handled inside ``tempfile.mkstemp``, after it made the file and before it returned the name, left
    # an empty file behind (seen under load). The name holds this process's id, so no other process
    # makes it, and removing it when it exists removes only our own.
    tmp: Path | None = None
    try:
        for _ in range(100):
            tmp = folder / f".{target.name}.{TMP_TAG}{os.getpid()}.{secrets.token_hex(4)}.tmp{target.suffix}"
            try:
                os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))
                break
            except FileExistsError:
                continue
            except OSError as exc:
                tmp = None
                raise SkytoolError(f"{target}: cannot write in {folder} ({exc.strerror or exc})") from None
        else:
            tmp = None  # the last name tried is not ours to remove
            raise SkytoolError(f"{target}: cannot find a free temporary name in {folder}")
        yield tmp
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, target)
    except BaseException:
        if tmp is not None:
            with contextlib.suppress(OSError):
                tmp.unlink()
        raise


@contextlib.contextmanager
def deferred_interrupts() -> Iterator[list[int]]:
    """Hold SIGINT and SIGTERM while the best result so far is written: a second Ctrl-C (or a SIGTERM)
    then waits until the file is whole, and is raised when the block ends. Yields the signals held."""
    import signal

    held: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield held
        return
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}

    def hold(signum: int, frame: Any) -> None:
        held.append(signum)

    for s in previous:
        signal.signal(s, hold)
    try:
        yield held
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        if held:
            os.kill(os.getpid(), held[0])  # now that the result is written


def named(text: str, tmp: Path | str, target: Path | str) -> str:
    """``text`` (a library's error) with the temporary file's name replaced by the target's: the user
    never hears of the hidden temporary file."""
    return " ".join(str(text).replace(str(tmp), str(target)).split())
