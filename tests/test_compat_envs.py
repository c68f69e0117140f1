"""The compat suite's environment maker on a machine where a tool cannot be installed: the test
skips with one line naming the tool and the free disk, and no half-made environment is left to hold
the space the next tool's environment needs."""

import pytest
from compat_envs import ENVS, compat_python


def test_an_environment_that_cannot_be_made_skips_in_one_line(tmp_path, monkeypatch):
    (tmp_path / "a-file").write_text("")
    monkeypatch.setenv("THAW_COMPAT_ENVS", str(tmp_path / "a-file" / "envs"))  # a folder under a file
    with pytest.raises(pytest.skip.Exception) as skipped:
        compat_python("openpi")
    line = str(skipped.value)
    assert "\n" not in line and "typing-extensions cannot be installed here" in line and "GiB free" in line


def test_a_failed_install_is_removed_and_skips(tmp_path, monkeypatch):
    monkeypatch.setenv("THAW_COMPAT_ENVS", str(tmp_path))
    monkeypatch.setitem(ENVS, "missing", ([str(tmp_path / "no-such-package")], "import sys"))
    with pytest.raises(pytest.skip.Exception) as skipped:
        compat_python("missing")
    assert "no-such-package cannot be installed here" in str(skipped.value)
    assert not (tmp_path / "missing").exists()
