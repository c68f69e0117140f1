"""Digests of the files an artefact holds, so that what is read is what was written.

Every folder the harness writes (a dataset, a policy, a checkpoint, an evaluation run) keeps
`digests.json` at its root::

    {"format": "thaw-digests/1", "algorithm": "sha256", "source": "thaw" | "first-use",
     "files": {"data/chunk-000/file-000.parquet": {"sha256": "...", "size": 1234}, ...}}

Writers `record` each file once it is complete (the manifest is rewritten atomically, merged with
what it already lists); readers `verify` a file before using it and refuse a mismatch in one line
naming the file. A file is hashed once per process while its inode, size and mtime stay the same
(a training start verifies each data file when it first opens it, never again per sample).

A parquet file (frames with their images stored inside, LeRobot's `image` features) also lists the
digest of each BLOCK-byte piece: a reader opens it through `open_verified`, which checks only the
pieces it reads (a training start reads the small state/action columns of every file, never the
images; an episode's images are checked when that episode is first decoded).

sha256 because hashlib's uses the CPU's SHA instructions where present (about twice blake2b's
speed on the machines measured) and needs no dependency. A file the manifest does not list (a
folder written before digests existed, or a file added by another tool) is read unverified;
a listed file that is missing, shorter, longer or different is refused.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import threading
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from harness.errors import ThawError

MANIFEST = "digests.json"
FORMAT = "thaw-digests/1"
ALGORITHM = "sha256"
_BLOCK = 1 << 22
BLOCK = 1 << 18  # bytes per piece of a block-verified file: a start that reads 1 kB of a piece hashes 256 kB
BLOCKED_SUFFIXES = (".parquet",)  # files read in parts (a column at a time), so verified a piece at a time
_DIGEST_HEX = 32  # a piece's digest: sha256 cut to 128 bits (ample to see damage; keeps manifests small)

_verified: dict[tuple, bool] = {}  # (path, dev, inode, size, mtime, digest) already checked by this process
_pieces: dict[tuple, set[int]] = {}  # the same key -> pieces of it already checked (open_verified)
_manifests: dict[tuple, dict] = {}  # manifest path + its stat -> parsed files mapping
_lock = threading.Lock()
# what this process has hashed to verify files: what `thaw bench integrity` reports as the cost
hashed = {"files": 0, "bytes": 0, "seconds": 0.0}


class IntegrityError(ThawError):
    """A file differs from the digest recorded when it was written; the message names the file."""


def file_digest(path: str | Path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, ALGORITHM).hexdigest()


def _entry(path: Path) -> dict[str, Any]:
    size = path.stat().st_size
    if path.suffix not in BLOCKED_SUFFIXES or size <= 4 * BLOCK:
        return {ALGORITHM: file_digest(path), "size": size}
    whole, blocks = hashlib.new(ALGORITHM), []
    with open(path, "rb") as f:  # one pass: the whole file's digest and each piece's
        while piece := f.read(BLOCK):
            whole.update(piece)
            blocks.append(hashlib.new(ALGORITHM, piece).hexdigest()[:_DIGEST_HEX])
    return {ALGORITHM: whole.hexdigest(), "size": size, "block": BLOCK, "blocks": blocks}


def manifest_path(root: str | Path) -> Path:
    return Path(root) / MANIFEST


def read_manifest(root: str | Path) -> dict[str, Any] | None:
    """The manifest of `root`, or None where it has none; a damaged one is one line naming it."""
    path = manifest_path(root)
    try:
        st = path.stat()
    except (FileNotFoundError, NotADirectoryError):
        return None
    key = (str(path), st.st_ino, st.st_size, st.st_mtime_ns)
    cached = _manifests.get(key)
    if cached is not None:
        return cached
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        data = None
    except OSError as exc:
        raise IntegrityError(f"digest manifest '{path}' cannot be read: {exc.strerror}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT or not isinstance(data.get("files"), dict):
        raise IntegrityError(f"digest manifest '{path}' is damaged (not a {FORMAT} JSON object); "
                             "restore the folder or regenerate it")
    _manifests[key] = data
    return data


def record(root: str | Path, paths: Iterable[str | Path], source: str = "thaw", **fields: Any) -> Path:
    """Add (or replace) the digests of `paths` (files under `root`) to root's manifest.

    `fields`: facts stored beside the files (an evaluation's episode count)."""
    from harness.io import atomic_write_json

    root = Path(root)
    old = read_manifest(root) or {}
    files = dict(old.get("files", {}))
    base = root.absolute()
    for p in paths:
        # a relative path is relative to the working directory, as everywhere else (`root / name` from a
        # caller whose root is itself relative must not become root/root/name)
        full = Path(p).absolute()
        rel = full.relative_to(base).as_posix()
        if rel == MANIFEST:
            continue
        files[rel] = _entry(full)
    data = {**{k: v for k, v in old.items() if k != "files"}, **fields,
            "format": FORMAT, "algorithm": ALGORITHM, "source": old.get("source", source), "files": files}
    return atomic_write_json(manifest_path(root), data)


def write_recorded(root: str | Path, path: str | Path, text: str) -> Path:
    """Write `text` to `path` (a file under `root`) atomically, with its digest in root's manifest.

    For a file rewritten in place (a run's record, marked complete at the end): the manifest first
    lists the new digest with the old one as `previous`, then the file is replaced, then `previous`
    is dropped; a kill at any point leaves the file matching a digest the manifest lists. Writers of one
    folder take turns (two sweeps' aggregates filing memberships of one evaluation at once), so neither's
    entry is lost from the manifest."""
    from harness.io import disk_error
    from harness.locks import serialized

    try:
        with serialized(manifest_path(root)):
            return _write_recorded(Path(root), Path(path), text)
    except OSError as exc:  # the lock file itself on a full or read-only disk: one line naming the folder
        raise (disk_error(exc, Path(root)) or exc) from None


def _write_recorded(root: Path, path: Path, text: str) -> Path:
    from harness.io import atomic_write_json, atomic_write_text

    rel = path.absolute().relative_to(root.absolute()).as_posix()
    data = text.encode("utf-8")
    new = {ALGORITHM: hashlib.new(ALGORITHM, data).hexdigest(), "size": len(data)}
    old = read_manifest(root) or {}
    files = dict(old.get("files", {}))
    current = files.get(rel)
    head = {**{k: v for k, v in old.items() if k != "files"}, "format": FORMAT, "algorithm": ALGORITHM,
            "source": old.get("source", "thaw")}
    if current is not None and current.get(ALGORITHM) != new[ALGORITHM] and path.is_file():
        previous = {k: current[k] for k in (ALGORITHM, "size") if k in current}
        atomic_write_json(manifest_path(root), {**head, "files": {**files, rel: {**new, "previous": previous}}})
    atomic_write_text(path, text)
    if files.get(rel) != new:
        atomic_write_json(manifest_path(root), {**head, "files": {**files, rel: new}})
    return path


def write_json_recorded(root: str | Path, path: str | Path, data: Any) -> Path:
    """`write_recorded` of JSON as harness.io.atomic_write_json formats it."""
    from harness.io import json_text

    return write_recorded(root, path, json_text(data))


def record_tree(root: str | Path, source: str = "thaw", skip: Iterable[str] = (), **fields: Any) -> Path:
    """Record every file under `root` (hidden files, lock files and `skip` prefixes excluded)."""
    root = Path(root)
    skip = tuple(skip)
    return record(root, [p for p in sorted(root.rglob("*")) if p.is_file() and _listed(p.relative_to(root), skip)],
                  source, **fields)


def _listed(rel: Path, skip: tuple[str, ...]) -> bool:
    return not any(part.startswith(".") for part in rel.parts) and not rel.as_posix().startswith(skip) \
        and rel.as_posix() != MANIFEST


def recorded(root: str | Path, rel: str) -> dict | None:
    m = read_manifest(root)
    return None if m is None else m["files"].get(rel)


def _stat_checked(path: Path, base: Path, entry: dict, what: str) -> os.stat_result:
    try:
        st = path.stat()
    except FileNotFoundError:
        raise IntegrityError(f"{what} '{path}' is missing, though {manifest_path(base)} lists it: the folder is "
                             "incomplete; restore or regenerate it") from None
    if st.st_size != entry.get("size"):
        raise IntegrityError(f"{what} '{path}' is {st.st_size} bytes, but {entry.get('size')} were written "
                             f"({manifest_path(base)}): it is truncated or was changed; restore or regenerate it")
    return st


def _key(path: Path, st: os.stat_result, entry: dict) -> tuple:
    return (str(path.absolute()), st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, entry.get(ALGORITHM))


def verify(path: str | Path, root: str | Path | None = None, what: str = "file", lazy: bool = False) -> Path:
    """Check `path` against the digest `root`'s manifest holds for it (root: the nearest folder above
    `path` whose manifest lists it) and return it; a mismatch is one IntegrityError naming the file.

    `lazy`: a file with piece digests gets its size checked only, for a caller that then reads it
    through `open_verified` (which checks each piece it reads)."""
    path = Path(path)
    found = _find(path, root)
    if found is None:
        return path
    base, entry = found
    if "previous" not in entry:
        return _verify_entry(path, base, entry, what, lazy)
    try:  # a rewrite was under way (write_recorded): either the old content or the new is what was written
        return _verify_entry(path, base, {k: v for k, v in entry.items() if k != "previous"}, what, lazy)
    except IntegrityError:
        return _verify_entry(path, base, entry["previous"], what, lazy)


def _verify_entry(path: Path, base: Path, entry: dict, what: str, lazy: bool) -> Path:
    st = _stat_checked(path, base, entry, what)
    want = entry.get(ALGORITHM)
    key = _key(path, st, entry)
    if key in _verified or (lazy and entry.get("blocks")):
        return path
    t0 = time.perf_counter()
    actual = file_digest(path)
    with _lock:
        hashed["files"] += 1
        hashed["bytes"] += st.st_size
        hashed["seconds"] += time.perf_counter() - t0
    if actual != want:
        raise IntegrityError(f"{what} '{path}' does not match the digest recorded when it was written "
                             f"({manifest_path(base)}): it is damaged or was changed; restore or regenerate it")
    with _lock:
        _verified[key] = True
    return path


class _PieceReader(io.RawIOBase):
    """A read-only file whose every read is first checked against the digests of the pieces it covers
    (each piece hashed once per process); what pyarrow reads a column at a time through."""

    def __init__(self, path: Path, base: Path, entry: dict, what: str, key: tuple):
        super().__init__()
        self._f = open(path, "rb")  # noqa: SIM115 - closed with this reader
        self._path, self._base, self._entry, self._what, self._key = path, base, entry, what, key
        self._pos, self._size, self._block = 0, int(entry["size"]), int(entry["block"])

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def tell(self) -> int:
        return self._pos

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        self._pos = {io.SEEK_SET: 0, io.SEEK_CUR: self._pos, io.SEEK_END: self._size}[whence] + offset
        return self._pos

    def readinto(self, buffer) -> int:
        n = min(len(buffer), max(self._size - self._pos, 0))
        if n <= 0:
            return 0
        self._check(self._pos, self._pos + n)
        data = os.pread(self._f.fileno(), n, self._pos)
        buffer[:len(data)] = data
        self._pos += len(data)
        return len(data)

    def _check(self, start: int, stop: int) -> None:
        done = _pieces.setdefault(self._key, set())
        for i in range(start // self._block, (stop - 1) // self._block + 1):
            if i in done:
                continue
            t0 = time.perf_counter()
            piece = os.pread(self._f.fileno(), self._block, i * self._block)
            actual = hashlib.new(ALGORITHM, piece).hexdigest()[:_DIGEST_HEX]
            with _lock:
                hashed["bytes"] += len(piece)
                hashed["seconds"] += time.perf_counter() - t0
            if actual != self._entry["blocks"][i]:
                raise IntegrityError(
                    f"{self._what} '{self._path}' does not match the digest recorded when it was written "
                    f"(bytes {i * self._block}..{i * self._block + len(piece)}, {manifest_path(self._base)}): "
                    "it is damaged or was changed; restore or regenerate it")
            with _lock:
                done.add(i)
                if len(done) == len(self._entry["blocks"]):
                    _verified[self._key] = True  # every piece checked: the whole file is

    def close(self) -> None:
        self._f.close()
        super().close()


def open_verified(path: str | Path, root: str | Path | None = None, what: str = "file"):
    """`path` opened for reading (binary), verified: a file with piece digests through a reader that checks
    each piece it reads, any other listed file verified whole first; an unlisted file as it is."""
    path = Path(path)
    found = _find(path, root)
    if found is None:
        return open(path, "rb")  # noqa: SIM115 - the caller closes it
    base, entry = found
    if not entry.get("blocks"):
        verify(path, base, what)
        return open(path, "rb")  # noqa: SIM115
    st = _stat_checked(path, base, entry, what)
    return _PieceReader(path, base, entry, what, _key(path, st, entry))


def verify_many(paths: Iterable[str | Path], root: str | Path | None = None, what: str = "file",
                threads: int | None = None, lazy: bool = False) -> None:
    """`verify` each path, several at once: hashlib releases the GIL while it hashes, so a start that
    checks many files (a dataset's frame files) runs at the disk's speed on a multi-core node."""
    from concurrent.futures import ThreadPoolExecutor

    paths = list(paths)
    threads = threads or min(8, os.cpu_count() or 1, max(len(paths), 1))
    if threads <= 1 or len(paths) <= 1:
        for p in paths:
            verify(p, root, what, lazy)
        return
    with ThreadPoolExecutor(threads) as pool:
        for _ in pool.map(lambda p: verify(p, root, what, lazy), paths):
            pass


def _find(path: Path, root: str | Path | None) -> tuple[Path, dict] | None:
    candidates = [Path(root)] if root is not None else list(path.absolute().parents)
    for base in candidates:
        try:
            rel = path.absolute().relative_to(base.absolute()).as_posix()
        except ValueError:
            continue
        entry = recorded(base, rel)
        if entry is not None:
            return base, entry
    return None


def check_present(root: str | Path, prefix: str = "", what: str = "file") -> int:
    """Every file root's manifest lists under `prefix` exists with its recorded size (a stat each,
    no hashing): a start finds a missing or cut video at once, not at the step that reads it."""
    m = read_manifest(root)
    if m is None:
        return 0
    listed = [(rel, e) for rel, e in sorted(m["files"].items()) if rel.startswith(prefix)]
    for rel, entry in listed:
        path = Path(root) / rel
        try:
            size = path.stat().st_size
        except FileNotFoundError:
            raise IntegrityError(f"{what} '{path}' is missing, though {manifest_path(root)} lists it: the folder "
                                 "is incomplete; restore or regenerate it") from None
        if size not in (entry.get("size"), entry.get("previous", {}).get("size")):
            raise IntegrityError(f"{what} '{path}' is {size} bytes, but {entry.get('size')} were written "
                                 f"({manifest_path(root)}): it is truncated or was changed; restore or regenerate it")
    return len(listed)


def verify_tree(root: str | Path, what: str = "file") -> int:
    """Verify every file root's manifest lists; -> how many."""
    m = read_manifest(root)
    if m is None:
        return 0
    for rel in sorted(m["files"]):
        verify(Path(root) / rel, root, what)
    return len(m["files"])


def digest_of_manifest(root: str | Path) -> str | None:
    """One digest for everything root's manifest lists (a dataset's content identity), or None."""
    m = read_manifest(root)
    if m is None:
        return None
    return hashlib.sha256(json.dumps(m["files"], sort_keys=True).encode()).hexdigest()


SMALL = 1 << 20  # unlisted files up to this size are known by their bytes, larger ones by size and time


def content_id(path: str | Path | None) -> str | None:
    """What the file or folder at `path` holds, as one short digest, or None where `path` is no local
    file or folder (a hub name, a path the planning machine does not see). Stage ids include it, so a
    teacher retrained in place or a dataset regenerated under the same path is a new cache and a new
    training rather than the old ones reused.

    A folder's files its manifest lists are known by their recorded digests where the harness wrote
    them (source "thaw": the bytes, so a regeneration that writes the same bytes keeps its id); every
    other file by its bytes up to SMALL (a dataset's meta/ JSON: its normalisation statistics) and
    beyond that by size and modification time, which a tool rewriting it changes. A manifest that
    first use is still filling in is left out, so reading a foreign dataset does not change its id."""
    if path is None:
        return None
    root = Path(path)
    try:
        if root.is_file():
            return "f" + _digest_of([_file_identity(root, root.name)])
        if not root.is_dir():
            return None
    except OSError:
        return None
    m = read_manifest(root)
    listed = m["files"] if m is not None and m.get("source") == "thaw" else {}
    parts = [(rel, entry.get(ALGORITHM)) for rel, entry in sorted(listed.items())]
    for f in sorted(root.rglob("*")):
        rel = f.relative_to(root).as_posix()
        if rel in listed or rel == MANIFEST or not f.is_file():
            continue
        parts.append(_file_identity(f, rel))
    return "d" + _digest_of(parts)


def _file_identity(f: Path, rel: str) -> tuple:
    st = f.stat()
    return (rel, file_digest(f)) if st.st_size <= SMALL else (rel, st.st_size, st.st_mtime_ns)


def _digest_of(parts: list) -> str:
    return hashlib.sha256(json.dumps(parts).encode()).hexdigest()[:16]


def forget() -> None:
    """Drop what this process has verified (tests that damage a file in place and read it again)."""
    with _lock:
        _verified.clear()
        _pieces.clear()
        _manifests.clear()
