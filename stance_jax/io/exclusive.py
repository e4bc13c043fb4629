"""Writing output safely: one writer per place, and Ctrl-C held back while finished files move in.

:func:`exclusive_lock` takes ``fcntl.flock`` on a lock file in a folder.  The kernel releases
the lock when its holder exits, however it exits, so a killed holder never blocks the next run;
the file holds the holder's pid and host (for the refusal message) and is removed when the lock is
released (a file left by ``kill -9`` is harmless: it is locked again and reused).
:func:`interrupts_deferred` postpones SIGINT across a few renames, so that Ctrl-C cannot leave
half of an output moved into place.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import pathlib
import signal
import socket
import threading


class OutputLocked(RuntimeError):
    """Another process holds the lock of the place this one would write."""


@contextlib.contextmanager
def exclusive_lock(folder: str | os.PathLike, name: str):
    """Hold an exclusive lock on the existing ``folder`` (lock file ``folder/name``) while the block
    runs.

    Raises :class:`OutputLocked` naming the holder if another process holds it, ``OSError`` if
    the lock file cannot be created (an unwritable folder).
    """
    path = pathlib.Path(folder) / name
    descriptor = _acquire(path)
    try:
        yield path
    finally:
        if _same_file(descriptor, path):  # gone already when the holder removed its folder
            path.unlink()
        os.close(descriptor)


def _acquire(path: pathlib.Path) -> int:
    while True:
        descriptor = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _holder(descriptor)
            os.close(descriptor)
            raise OutputLocked(
                f"{path.parent} is being written by {holder}; wait for it to finish "
                f"or choose another output"
            ) from None
        except BaseException:
            os.close(descriptor)
            raise
        if _same_file(descriptor, path):
            os.ftruncate(descriptor, 0)
            os.write(descriptor, f"{os.getpid()} {socket.gethostname()}\n".encode())
            return descriptor
        os.close(
            descriptor
        )  # the previous holder removed this file as it finished: lock the new one


def _same_file(descriptor: int, path: pathlib.Path) -> bool:
    try:
        on_disk = os.stat(path)
    except FileNotFoundError:
        return False
    held = os.fstat(descriptor)
    return (on_disk.st_dev, on_disk.st_ino) == (held.st_dev, held.st_ino)


def _holder(descriptor: int) -> str:
    """``pid N`` (with ``on HOST`` for another host) from the lock file, or ``another process``."""
    fields = os.pread(descriptor, 256, 0).decode(errors="replace").split()
    if not fields or not fields[0].isdigit():
        return "another process"
    host = f" on {fields[1]}" if len(fields) > 1 and fields[1] != socket.gethostname() else ""
    return f"another process (pid {fields[0]}{host})"


@contextlib.contextmanager
def interrupts_deferred():
    """Postpone SIGINT (Ctrl-C) until the block is done; one that came in is delivered after it.

    Only the main thread receives signals in Python; elsewhere the block runs unguarded.  A SIGINT
    that the process ignores (inherited from ``nohup`` or a shell's background job) stays ignored.
    """
    if (
        threading.current_thread() is not threading.main_thread()
        or signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    ):
        yield
        return
    received = []
    previous = signal.signal(signal.SIGINT, lambda number, frame: received.append(number))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if received:
            signal.raise_signal(signal.SIGINT)
