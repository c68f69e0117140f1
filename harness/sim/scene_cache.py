"""Compiled MuJoCo scenes kept on disk, so that a process building a scene it has built before loads it.

Compiling a robosuite scene's XML is 1-2 CPU-seconds, paid by every worker that generates data or
runs episodes, once per task; loading the compiled binary (MJB) is about 0.25 s. On a 2-core
machine that compile is most of an evaluation's start-up, which nothing can overlap.

An entry is keyed by what the compiled model is made of: MuJoCo's version, the XML text, and the
size and modification time of every file the XML names (meshes, textures: the binary embeds
them, so an edited asset must miss). Beside each binary (`KEY.mjb`, loaded by MuJoCo straight
from its path) lies the SHA-256 of its bytes (`KEY.sha256`); a damaged entry fails that check, is
compiled afresh and rewritten, never loaded. Files are written to a temporary name and renamed,
so processes building the same scene at once race harmlessly: each rename puts the same bytes in
place. A scene this process has compiled already is compiled again rather than loaded: MuJoCo
keeps the parsed meshes and textures of its compiles, so a second compile (0.1-0.2 s) beats a load
(about 0.25 s for a 64 MB binary); the first compile in a process is what costs 1-2 s.

A robosuite scene's binary is large (tens of MB: its meshes and textures), so the directory is
kept under `THAW_SCENE_CACHE_MB` (default 2048) by removing the entries loaded least recently.
`THAW_SCENE_CACHE` names the directory (default `$XDG_CACHE_HOME/thaw/scenes`, i.e.
`~/.cache/thaw/scenes`); `THAW_SCENE_CACHE=off` compiles every time.
"""

from __future__ import annotations

import hashlib
import os
import re
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np

from harness.errors import ThawError

_DEFAULT_MB = 2048
_STALE_TMP_S = 3600.0
_FILE_ATTR = re.compile(r'\bfile="([^"]+)"')
_COMPILED_HERE: set[str] = set()  # keys this process compiled: MuJoCo holds their parsed assets


def directory() -> Path | None:
    """The cache's directory, or None when it is switched off."""
    named = os.environ.get("THAW_SCENE_CACHE", "")
    if named.lower() == "off":
        return None
    if named:
        return Path(named)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "thaw" / "scenes"


def key(xml: str) -> str | None:
    """What the compiled model of `xml` depends on, hashed; None when a file it names cannot be
    found (a path relative to a directory the XML alone does not give): such a scene is not cached."""
    h = hashlib.sha256()
    h.update(f"mujoco {mujoco.__version__}\n".encode())
    h.update(xml.encode())
    for name in sorted(set(_FILE_ATTR.findall(xml))):
        try:
            st = os.stat(name)
        except OSError:
            return None
        h.update(f"\n{name} {st.st_size} {st.st_mtime_ns}".encode())
    return h.hexdigest()


def _sidecar(path: Path) -> Path:
    return path.with_suffix(".sha256")


def _load(path: Path) -> mujoco.MjModel | None:
    try:
        body, digest = path.read_bytes(), _sidecar(path).read_text().strip()
    except OSError:
        return None
    if hashlib.sha256(body).hexdigest() != digest:
        return None  # truncated, damaged or half-written: compiled afresh and rewritten
    try:
        # from its path, not from the bytes just read: MuJoCo's own file read is twice as fast as
        # handing it the buffer; a rename meanwhile can only put the same bytes there
        model = mujoco.MjModel.from_binary_path(str(path))
    except ValueError:
        return None
    try:
        os.utime(path)  # loaded now: the last to be pruned
    except OSError:
        pass
    return model


def _write(path: Path, data: bytes) -> None:
    # harness.io.atomic_write_bytes without its fsync (and harness.io is a sibling floor, not below this one): a cache entry needs no durability (a torn one
    # fails its digest and is compiled again), and fsyncing 64 MB per scene slowed the test suite
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except OSError:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def _limit_bytes() -> int:
    raw = os.environ.get("THAW_SCENE_CACHE_MB", "")
    try:
        mb = float(raw) if raw else _DEFAULT_MB
    except ValueError:
        mb = -1.0
    if not mb >= 0:
        raise ThawError(f"THAW_SCENE_CACHE_MB={raw!r}: expected the compiled-scene cache's size limit in MB, "
                        f"a number >= 0 (default {_DEFAULT_MB})")
    return int(mb * 2**20)


def _prune(folder: Path, keep: Path) -> None:
    """Remove the least recently loaded entries until the folder fits its limit (`keep` stays)."""
    now, entries = time.time(), []
    for p in folder.glob("*.tmp"):  # a writer killed between its write and its rename
        try:
            if now - p.stat().st_mtime > _STALE_TMP_S:
                p.unlink()
        except OSError:
            pass
    for p in folder.glob("*.mjb"):
        try:
            st = p.stat()
        except OSError:
            continue  # removed by another process meanwhile
        entries.append((st.st_mtime_ns, st.st_size, p))
    total, limit = sum(size for _, size, _ in entries), _limit_bytes()
    for _, size, p in sorted(entries):
        if total <= limit:
            break
        if p == keep:
            continue
        for f in (p, _sidecar(p)):
            try:
                f.unlink()
            except OSError:
                pass
        total -= size


def _store(path: Path, model: mujoco.MjModel) -> None:
    body = np.zeros(mujoco.mj_sizeModel(model), np.uint8)
    mujoco.mj_saveModel(model, None, body)
    body = body.tobytes()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        _write(path, body)
        _write(_sidecar(path), hashlib.sha256(body).hexdigest().encode())
        _prune(path.parent, keep=path)
    except OSError:
        pass  # a read-only or full disk costs this process its speed-up, never its scene


def _compile(xml: str) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(xml)


def compiled(xml: str) -> mujoco.MjModel:
    """The MjModel of `xml`: loaded from the cache when it holds this scene, else compiled (and kept)."""
    folder, k = directory(), key(xml)
    if folder is None or k is None:
        return _compile(xml)
    path = folder / f"{k}.mjb"
    if k in _COMPILED_HERE:
        return _compile(xml)
    model = _load(path)
    if model is None:
        model = _compile(xml)
        _COMPILED_HERE.add(k)
        _store(path, model)
    return model
