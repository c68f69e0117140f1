"""Inter-process locks on the results store's folders (filelock: flock on POSIX).

Two kinds, for two kinds of writer:
- `serialized(path)` waits its turn: short read-modify-writes of one file (real-robot trials), where
  every writer must land and none may overwrite another's rows.
- `claim(folder, what)` does not wait: the one writer of a long-lived folder (an evaluation's run,
  a cache or dataset being built). A second writer is refused in one line, so two processes never
  interleave their records; a killed holder releases its claim with its process.
"""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path

from filelock import FileLock, Timeout

from harness.errors import ThawError

LOCK_SUFFIX = ".lock"
_HELD: dict[Path, FileLock] = {}  # claims held by this process, so re-claiming the same folder is a no-op


def lock_path(target: str | Path) -> Path:
    """The lock file of `target`: a hidden sibling, so the target folder stays exactly its content.
    The path is resolved: a symlinked alias of a folder is the same writer, and takes the same lock."""
    target = _resolved(target)
    return target.parent / f".{target.name}{LOCK_SUFFIX}"


@contextmanager
def serialized(target: str | Path, timeout: float = 600.0):
    """Hold `target`'s lock while the block runs, waiting up to `timeout` seconds for it."""
    path = lock_path(target)
    path.parent.mkdir(parents=True, exist_ok=True)
    lock = FileLock(str(path), timeout=timeout)
    try:
        lock.acquire()
    except Timeout:
        raise ThawError(f"'{target}' stayed locked by another process for {timeout:g} s ({path}); "
                        "is a writer stuck?") from None
    try:
        yield
    finally:
        lock.release()


def _resolved(target: str | Path) -> Path:
    return Path(target).expanduser().resolve()


def acquire_claim(target: str | Path, what: str) -> None:
    """Claim `target` for this process until `release_claim` (or the process ends), or refuse."""
    target = _resolved(target)
    if target in _HELD:
        return
    path = lock_path(target)
    path.parent.mkdir(parents=True, exist_ok=True)
    lock = FileLock(str(path), timeout=0)
    try:
        lock.acquire()
    except Timeout:
        raise ThawError(f"{what} '{target}' is being written by another process; wait for it to finish "
                        "(or stop it), or write somewhere else") from None
    _HELD[target] = lock


def release_claim(target: str | Path) -> None:
    lock = _HELD.pop(_resolved(target), None)
    if lock is not None:
        lock.release()


@contextmanager
def claim(target: str | Path, what: str):
    """The block runs as `target`'s only writer; a concurrent claimant gets one line and exit 2."""
    target = _resolved(target)
    held_before = target in _HELD
    acquire_claim(target, what)
    try:
        yield
    finally:
        if not held_before:
            release_claim(target)
