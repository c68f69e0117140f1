"""Where a study lives: chosen for the situation, or named by the user.

- journal (the default): Optuna's JournalFileBackend in the search folder. Trial processes
  report intermediate values while the driver asks and tells, and the journal's file lock is
  safe for several processes, on one machine or on a shared filesystem (SLURM).
- sqlite: one file, fine when one process at a time touches the study.
- an RDB URL (postgresql://..., mysql://...): a database server, for many workers at scale.
"""

from __future__ import annotations

from pathlib import Path


def storage_url(kind: str, root: Path) -> str:
    """A string that names the storage in every process (kept in the search manifest)."""
    if kind in ("auto", "journal"):
        return f"journal:{(root / 'study.journal').resolve()}"
    if kind == "sqlite":
        return f"sqlite:///{(root / 'study.db').resolve()}"
    return kind  # an RDB URL, used as given


def open_storage(url: str):
    import optuna

    if url.startswith("journal:"):
        from optuna.storages.journal import JournalFileBackend

        return optuna.storages.JournalStorage(JournalFileBackend(url.removeprefix("journal:")))
    return optuna.storages.RDBStorage(url)
