"""Optuna's own tools open a study `thaw search` ran, from what `search.json` records: the plain
journal path and its storage class. `optuna.load_study`, the `optuna` CLI and optuna-dashboard
(0.21, in its own environment, through its HTTP API) all list it."""

import json
import shutil
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
from compat_envs import compat_python
from test_compat_openpi import _free_port
from test_search import make_dataset, write_spec

pytestmark = pytest.mark.compat


def test_optunas_tools_open_the_study_thaw_search_ran(tmp_path):
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    spec = write_spec(tmp_path, make_dataset(tmp_path / "ds"), trials=2, workers=2)
    root = tmp_path / "root"
    # the real command, in its own process: it must also end cleanly (no traceback at interpreter exit)
    printed = subprocess.run([sys.executable, "-m", "harness.cli", "search", str(spec), "--root", str(root)],
                             capture_output=True, text=True, timeout=600)
    assert printed.returncode == 0, printed.stderr[-3000:]
    assert "Exception ignored" not in printed.stderr and "Traceback" not in printed.stderr, printed.stderr[-3000:]
    manifest = json.loads((root / "search.json").read_text())
    journal = manifest["storage"]
    assert manifest["storage_class"] == "JournalFileBackend" and Path(journal) == (root / "study.journal").resolve()
    assert f"optuna-dashboard {journal}" in printed.stdout  # the report says how to open it

    study = optuna.load_study(study_name="t", storage=JournalStorage(JournalFileBackend(journal)))
    assert len(study.trials) == 2
    cli = shutil.which("optuna", path=str(Path(sys.executable).parent))
    listed = subprocess.run([cli, "trials", "--study-name", "t", "--storage", journal, "-f", "json"],
                            capture_output=True, text=True, timeout=300)
    assert listed.returncode == 0, listed.stderr[-2000:]
    assert len(json.loads(listed.stdout)) == 2

    python = compat_python("optuna-dashboard")
    port = _free_port()
    proc = subprocess.Popen([str(python.parent / "optuna-dashboard"), journal, "--port", str(port), "--host",
                             "127.0.0.1"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        end, studies = time.time() + 120, None
        while studies is None and time.time() < end:
            assert proc.poll() is None, proc.communicate()[0][-3000:]
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/studies", timeout=2) as r:
                    studies = json.loads(r.read())["study_summaries"]
            except OSError:
                time.sleep(0.5)
        assert studies is not None, "optuna-dashboard never answered"
        assert [s["study_name"] for s in studies] == ["t"]
    finally:
        proc.terminate()
        proc.communicate(timeout=30)
