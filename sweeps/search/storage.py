"""Where a study lives: chosen for the situation, or named by the user.

- journal (the default): Optuna's JournalFileBackend in the search folder. Trial processes
  report intermediate values while the driver asks and tells, and the journal's file lock is
  safe for several processes, on one machine or on a shared filesystem (SLURM).
- sqlite: one file, fine when one process at a time touches the study.
- an RDB URL (postgresql://..., mysql://...): a database server, for many workers at scale.

The storage is named the way Optuna's own tools take it, so `search.json` can be handed to them
as it is: a journal is its plain file path (with `storage_class: JournalFileBackend`), which
`optuna.load_study(storage=JournalStorage(JournalFileBackend(path)))`, the `optuna` CLI's
`--storage PATH` and `optuna-dashboard PATH` all open; a database is its URL.
"""

from __future__ import annotations

import shlex
from pathlib import Path

JOURNAL = "JournalFileBackend"
RDB = "RDBStorage"


def storage_url(kind: str, root: Path) -> tuple[str, str]:
    """(storage, storage class) naming the study's storage in every process (kept in search.json)."""
    if kind in ("auto", "journal"):
        return str((root / "study.journal").resolve()), JOURNAL
    if kind == "sqlite":
        return f"sqlite:///{(root / 'study.db').resolve()}", RDB
    return kind, RDB  # an RDB URL, used as given


def _journal_path(url: str, storage_class: str | None) -> str | None:
    if url.startswith("journal:"):  # how search.json named a journal before
        return url.removeprefix("journal:")
    if storage_class == JOURNAL or (storage_class is None and "://" not in url):
        return url
    return None


def open_storage(url: str, storage_class: str | None = None):
    import optuna

    path = _journal_path(url, storage_class)
    if path is not None:
        from optuna.storages.journal import JournalFileBackend

        return optuna.storages.JournalStorage(JournalFileBackend(path))
    return optuna.storages.RDBStorage(url)


def tool_commands(study: str, url: str, storage_class: str | None = None) -> list[str]:
    """The commands that open this study in Optuna's own tools."""
    path = _journal_path(url, storage_class)
    where = shlex.quote(path if path is not None else url)
    return [f"optuna-dashboard {where}", f"optuna trials --study-name {shlex.quote(study)} --storage {where}"]
