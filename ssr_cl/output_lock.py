"""One run writes an output at a time: an exclusive lock on the output's name.

``OutputLock(path)`` takes a non-blocking ``flock`` on ``.NAME.lock`` beside ``path`` (NAME is
the output's file name, ``m.exr`` for the sequence ``m.0000.exr, m.0001.exr...``); a second
run on the same output fails at once with a one-line ``SsrError`` instead of mixing its frames
with the first run's. The lock file is removed on release. Taking the lock checks that the
file locked is still the one at that name (a run releasing it unlinks the name), so two runs
can never both hold it. The lock dies with its process (a killed run holds nothing).
"""

from __future__ import annotations

import fcntl
import os

from ssr_cl.errors import SsrError


def lock_path(path) -> str:
    directory, name = os.path.split(os.path.abspath(os.fspath(path)))
    return os.path.join(directory, f".{name}.lock")


class OutputLock:
    def __init__(self, path):
        self.path = os.fspath(path)
        self.file = lock_path(path)
        self._fd: int | None = None

    def acquire(self) -> "OutputLock":
        for _ in range(8):
            try:
                fd = os.open(self.file, os.O_RDWR | os.O_CREAT, 0o666)
            except OSError as e:
                raise SsrError(f"cannot lock {self.path} ({self.file}): {e.strerror}") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                os.close(fd)
                raise SsrError(f"another ssr-cl run is writing {self.path} (it holds {self.file})") from None
            try:
                same = os.stat(self.file).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                self._fd = fd
                return self
            os.close(fd)  # the holder released and unlinked it meanwhile: lock the new one
        raise SsrError(f"cannot lock {self.path}: {self.file} keeps changing")

    def release(self) -> None:
        if self._fd is None:
            return
        try:
            os.unlink(self.file)
        except OSError:
            pass
        os.close(self._fd)  # closing releases the flock
        self._fd = None

    def __enter__(self) -> "OutputLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
