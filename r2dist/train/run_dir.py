"""A run's output directory: one run at a time, and ``resume=none`` deletes only its own files.

The lock (``.r2dist.lock``) holds its owner's pid and host and an ``flock``, which
the kernel drops when the owner dies: a second run in the same directory stops
with the owner's name, and a file left by a dead run is taken over with a note.

The marker (``.r2dist-run.json``) lists the entries of the directory that runs
recorded here created. ``resume=none`` deletes exactly those, and stops (rather
than fall back to continuing the old run) when anything else stands in the way:
an entry no run recorded, a symbolic link (never followed, never removed), the
working directory, or a deletion that fails.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import shutil
import socket
import sys
from pathlib import Path
from types import TracebackType

from r2dist.train.checkpoint import write_json_atomic
from r2dist.train.errors import RunError

LOCK_FILE = ".r2dist.lock"
MARKER_FILE = ".r2dist-run.json"
# Everything a run writes at the top of its output directory.
RUN_ENTRIES = (
    "config.yaml",
    "run_state.json",
    "metrics.jsonl",
    "summary.json",
    "wandb_run_id",
    "checkpoints",
    "models",
    "eval",
    "media",
    "tables",
    "wandb",
)


class RunLock:
    """Exclusive use of an output directory while the ``with`` block runs."""

    def __init__(self, output_dir: Path) -> None:
        self.output_dir = Path(output_dir)
        self.path = self.output_dir / LOCK_FILE
        self._fd: int | None = None
        self._created = False

    def __enter__(self) -> RunLock:
        self._created = not self.output_dir.exists()
        self.output_dir.mkdir(parents=True, exist_ok=True)
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                owner = _read(fd)
                os.close(fd)
                if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK):
                    raise RunError(
                        f"output_dir {self.output_dir} is in use by another run "
                        f"({owner or 'owner unknown'}, lock {self.path}): wait for it to end "
                        "or choose another output_dir"
                    ) from None
                raise RunError(f"cannot lock {self.path}: {exc.strerror}") from None
            if _names(fd, self.path):
                break
            os.close(fd)  # the owner removed the file between our open and flock: again
        previous = _read(fd)
        if previous:
            print(
                f"note: taking over {self.path}, left by a run that no longer runs ({previous})",
                file=sys.stderr,
            )
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()}\n".encode(), 0)
        os.fsync(fd)
        self._fd = fd
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self._fd is None:
            return
        self.path.unlink(missing_ok=True)  # first: a run that opened it retries on a new file
        os.close(self._fd)  # closing drops the flock
        self._fd = None
        if self._created and not any(self.output_dir.iterdir()):
            self.output_dir.rmdir()  # a run that stopped before writing leaves no trace


def _read(fd: int) -> str:
    return os.pread(fd, 200, 0).decode("utf-8", "replace").strip()


def _names(fd: int, path: Path) -> bool:
    """Whether ``path`` still names the open file ``fd``."""
    try:
        st = path.stat()
    except FileNotFoundError:
        return False
    own = os.fstat(fd)
    return (st.st_dev, st.st_ino) == (own.st_dev, own.st_ino)


class RunFiles:
    """The marker of an output directory: which of ``RUN_ENTRIES`` runs here created."""

    def __init__(self, output_dir: Path) -> None:
        self.output_dir = Path(output_dir)
        self.path = self.output_dir / MARKER_FILE

    def written(self) -> set[str]:
        try:
            names = json.loads(self.path.read_text()).get("written", [])
        except (FileNotFoundError, ValueError, AttributeError):
            return set()  # no marker, or not ours: nothing counts as written by a run
        return set(names) & set(RUN_ENTRIES)

    def claim(self) -> None:
        """Record, before the run writes anything, the entries it is about to create."""
        absent = {n for n in RUN_ENTRIES if not os.path.lexists(self.output_dir / n)}
        self._write(self.written() | absent)

    def clear(self) -> None:
        """``resume=none``: delete every entry a run here created. RunError before deleting
        anything if an entry may not be deleted, and as soon as a deletion fails."""
        written = self.written()
        doomed = [self._deletable(name, written) for name in RUN_ENTRIES]
        for path in filter(None, doomed):
            try:
                if path.is_dir():
                    shutil.rmtree(path)  # removes links inside, never what they point to
                else:
                    path.unlink()
            except OSError as exc:
                raise RunError(
                    f"resume=none could not delete {path} ({exc.strerror}); stopping rather "
                    "than continue the old run"
                ) from None
        self._write(set())

    def _deletable(self, name: str, written: set[str]) -> Path | None:
        path = self.output_dir / name
        if not os.path.lexists(path):
            return None
        if name not in written:
            raise RunError(
                f"resume=none deletes only what runs in {self.output_dir} wrote, and no run "
                f"recorded writing {path} (in {MARKER_FILE}): move it away or choose another "
                "output_dir"
            )
        if path.is_symlink():
            raise RunError(
                f"resume=none does not delete through symbolic links, and {path} is one: "
                "remove it yourself"
            )
        cwd = Path.cwd().resolve()
        if path.resolve() == cwd or path.resolve() in cwd.parents:
            raise RunError(f"resume=none will not delete {path}: it holds the working directory")
        return path

    def _write(self, names: set[str]) -> None:
        write_json_atomic(self.path, {"written": sorted(names)})
