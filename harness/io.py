"""Atomic file writes: a reader sees the old file or the new one, never half of one."""

from __future__ import annotations

import errno
import json
import os
import re
import shutil
import tempfile
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from harness.errors import ThawError

# A name that becomes one folder: no separator (it would climb out of its root), no leading dot
# ('..', or a folder hidden from listings), no control characters
FOLDER_NAME = re.compile(r"^[^./\\\x00-\x1f][^/\\\x00-\x1f]*$")
# the filesystem refused a write for a reason of its own: one line naming the path, never a traceback
DISK_ERRORS = {errno.ENOSPC: "no space left on the device", errno.EDQUOT: "disk quota exceeded",
               errno.EROFS: "the filesystem is read-only"}


def disk_error(exc: BaseException, path: Path, size: int | None = None) -> ThawError | None:
    """A ThawError naming `path` (and the bytes it needed, where known) for a full or read-only disk.
    Writers in other languages report it in their own way: safetensors (Rust) as "os error 28",
    torch.save as a failed write with no code, which the filesystem's own state then explains."""
    code = exc.errno if isinstance(exc, OSError) else None
    if code is None and isinstance(exc, Exception):
        found = re.search(r"os error (\d+)", str(exc))
        code = int(found.group(1)) if found else None
        if code is None and "write" in str(exc).lower():
            code = _filesystem_state(path)
    if code not in DISK_ERRORS:
        return None
    need = f", {size:,} bytes needed" if size is not None else ""
    return ThawError(f"{DISK_ERRORS[code]} writing '{path}'{need}; {disk_remedy(code)}")


def disk_remedy(code: int) -> str:
    first = "write to a writable folder" if code == errno.EROFS else "free space or write elsewhere"
    return f"{first}, then re-run: finished work is kept and resumes"


def child_folder(root: str | Path, name: str, what: str) -> Path:
    """`root/name` for a user-given `name`, refused in one line when it would not stay inside root."""
    if not isinstance(name, str) or not FOLDER_NAME.match(name):
        raise ThawError(f"{what} {name!r} becomes a folder under '{root}': it may not contain '/' or '\\', "
                        "start with '.' or be empty")
    return Path(root) / name


def read_text(path: str | Path, what: str = "file") -> str:
    """A UTF-8 text file's content; a missing file, a folder or bytes that are not UTF-8 are one
    ThawError naming the file (a config saved in another encoding, a binary file given by mistake)."""
    path = Path(path)
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ThawError(f"{what} '{path}' is not UTF-8 text (byte {exc.start} is {exc.object[exc.start]:#04x}); "
                        "save it as UTF-8") from None
    except (FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError) as exc:
        raise ThawError(f"{what} '{path}' cannot be read: {exc.strerror.lower()}") from None


def load_yaml(path: str | Path, what: str = "YAML file", error: type[Exception] | None = None) -> Any:
    """A YAML file (safe loader: no Python objects); a syntax error is one line with its position."""
    import yaml

    text = read_text(path, what)
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise (error or ThawError)(f"{what} '{path}' is not valid YAML{at}: {problem}") from None


def read_json_file(path: str | Path, what: str = "JSON file") -> Any:
    """A JSON file; invalid JSON is one ThawError naming the file and the position."""
    try:
        return json.loads(read_text(path, what))
    except json.JSONDecodeError as exc:
        raise ThawError(f"{what} '{path}' is not valid JSON ({exc.msg} at line {exc.lineno}); "
                        "it is damaged: restore or regenerate it") from None


def load_safetensors(path: str | Path, what: str = "weights") -> dict:
    """Tensors of a safetensors file; a truncated, empty or forged file is one ThawError (safetensors
    checks the header against the file size before reading any tensor)."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    path = Path(path)
    if not path.is_file():
        raise ThawError(f"{what} '{path}' not found")
    try:
        return load_file(str(path))
    except (SafetensorError, OSError) as exc:
        raise _unreadable_safetensors(path, what, exc) from None


def read_safetensors_as(path: str | Path, dtypes: dict, what: str = "weights") -> dict:
    """The tensors of a safetensors file, each in `dtypes[key]` (a key without an entry keeps its
    own dtype), with one tensor more than the result in memory at any time: a tensor stored in its
    wanted dtype stays a view of the file's mapping; one to convert is read into its own buffer
    (pread) and dropped once converted, so a float32 file loads as bfloat16 without the float32
    copy of the whole file beside it."""
    from safetensors import SafetensorError, safe_open

    path = Path(path)
    if not path.is_file():
        raise ThawError(f"{what} '{path}' not found")
    try:
        with safe_open(str(path), framework="pt") as mapped, \
                safe_open(str(path), framework="pt", backend="pread") as read:
            out = {}
            for key in mapped.keys():
                want = dtypes.get(key)
                if want is None or mapped.get_slice(key).get_dtype() == _safetensors_dtypes().get(want):
                    out[key] = mapped.get_tensor(key)
                else:
                    out[key] = read.get_tensor(key).to(want)
            return out
    except (SafetensorError, OSError) as exc:
        raise _unreadable_safetensors(path, what, exc) from None


def _safetensors_dtypes() -> dict:
    import torch

    # the names safetensors' header gives the float dtypes a model is built in
    return {torch.float32: "F32", torch.bfloat16: "BF16", torch.float16: "F16", torch.float64: "F64"}


def _unreadable_safetensors(path: Path, what: str, exc: Exception) -> ThawError:
    return ThawError(f"{what} '{path}' is not a readable safetensors file ({exc}); "
                     "it is damaged: restore, re-export or retrain it")


def load_torch_state(path: str | Path, what: str = "training state") -> Any:
    """A torch.save file of plain tensors and containers (weights_only: no code runs on load);
    a damaged file, or one holding anything else, is one ThawError naming it."""
    import pickle
    import zipfile

    import torch

    path = Path(path)
    if not path.is_file():
        raise ThawError(f"{what} '{path}' not found")
    try:
        return torch.load(path, weights_only=True, map_location="cpu")
    except (pickle.UnpicklingError, RuntimeError, EOFError, zipfile.BadZipFile, ValueError) as exc:
        reason = str(exc).strip().splitlines()[0][:160] if str(exc).strip() else type(exc).__name__
        raise ThawError(f"{what} '{path}' cannot be loaded ({reason}); it is damaged or not a training state: "
                        "delete that checkpoint folder to resume from the one before") from None


def _filesystem_state(path: Path) -> int | None:
    """ENOSPC or EROFS where the filesystem holding `path` is full or read-only, else None."""
    try:
        st = os.statvfs(path.parent if not path.is_dir() else path)
    except OSError:
        return None
    if st.f_flag & os.ST_RDONLY:
        return errno.EROFS
    return errno.ENOSPC if st.f_bavail * st.f_frsize < (1 << 20) else None


def atomic_write(path: str | Path, write: Callable[[Path], None], size: int | None = None) -> Path:
    """Call `write(tmp_path)` on a temporary sibling, fsync it, then rename it over `path`.

    For writers that want a file name (parquet, video, safetensors); a crash leaves no partial `path`.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as exc:
        raise (disk_error(exc, path, size) or exc) from None
    os.close(fd)
    try:
        write(Path(tmp))
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        Path(tmp).unlink(missing_ok=True)
        if (err := disk_error(exc, path, size)) is not None:
            raise err from None
        raise
    return path


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    return atomic_write(path, lambda tmp: tmp.write_bytes(data), len(data))


def atomic_write_text(path: str | Path, text: str) -> Path:
    return atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"), len(text.encode()))


def json_text(data: Any, indent: int | None = 2) -> str:
    """JSON with sorted keys; NaN/inf are refused (they are not JSON). indent=None: compact (no spaces),
    for large files read by programs."""
    separators = (",", ":") if indent is None else None
    return json.dumps(data, indent=indent, sort_keys=True, allow_nan=False, separators=separators) + "\n"


def atomic_write_json(path: str | Path, data: Any, indent: int | None = 2) -> Path:
    """`json_text` of `data`, written atomically."""
    return atomic_write_text(path, json_text(data, indent))


@contextmanager
def atomic_dir(final: str | Path):
    """Yield a temporary sibling folder; on success it is renamed to `final` (replacing it)."""
    final = Path(final)
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(dir=final.parent, prefix=f".{final.name}.", suffix=".tmp"))
    except OSError as exc:
        raise (disk_error(exc, final) or exc) from None
    try:
        yield tmp
        if final.exists():
            old = final.with_name(f".{final.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            final.rename(old)
            tmp.rename(final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.rename(final)
    except BaseException as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if (err := disk_error(exc, final)) is not None:
            raise err from None
        raise
