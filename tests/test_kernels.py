"""Capping the CPU's floating-point kernels (harness.kernels): torch's, MKL's and oneDNN's together,
only where that can still take effect, never over what the user set."""

import json
import os
import subprocess
import sys

import pytest

from harness import kernels

AVX512_FLAGS = {"sse4_2", "avx", "avx2", "avx512f"}
AVX2_FLAGS = {"sse4_2", "avx", "avx2"}
CAPS = {"ATEN_CPU_CAPABILITY": "avx2", "MKL_ENABLE_INSTRUCTIONS": "AVX2", "ONEDNN_MAX_CPU_ISA": "AVX2"}


@pytest.fixture
def x86(monkeypatch):
    monkeypatch.setattr(kernels.platform, "machine", lambda: "x86_64")


def test_a_process_that_has_not_imported_torch_is_capped_with_all_three_variables(x86):
    environ = {"PATH": "/bin"}
    capped, line = kernels.limit_process("AVX2", environ, AVX512_FLAGS, torch_imported=False)
    assert capped and environ == {"PATH": "/bin", **CAPS}
    assert line.startswith("CPU kernels: torch, MKL and oneDNN capped at AVX2") and "\n" not in line
    # a CPU with exactly AVX2 is capped too (the caps change nothing there, and say what ran)
    environ = {}
    assert kernels.limit_process("AVX2", environ, AVX2_FLAGS, torch_imported=False)[0] and environ == CAPS
    assert kernels.limit_assignments("AVX2") == "ATEN_CPU_CAPABILITY=avx2 MKL_ENABLE_INSTRUCTIONS=AVX2 " \
                                                "ONEDNN_MAX_CPU_ISA=AVX2"


def test_what_the_user_set_is_kept_and_said(x86):
    environ = {"ATEN_CPU_CAPABILITY": "default"}
    capped, line = kernels.limit_process("AVX2", environ, AVX512_FLAGS, torch_imported=False)
    assert not capped and environ == {"ATEN_CPU_CAPABILITY": "default"}
    assert "as this environment sets them (ATEN_CPU_CAPABILITY=default)" in line
    assert line.endswith("the preset's are AVX2: " + kernels.limit_assignments("AVX2"))
    environ = dict(CAPS)
    capped, line = kernels.limit_process("AVX2", environ, AVX512_FLAGS, torch_imported=False)
    assert capped and environ == CAPS and "the preset's" not in line


def test_no_cap_where_it_cannot_take_effect(x86, monkeypatch):
    environ = {}
    capped, line = kernels.limit_process("AVX2", environ, {"sse4_2", "avx"}, torch_imported=False)
    assert not capped and environ == {} and "cannot run the preset's AVX2 kernels" in line
    # torch imported already: its kernels may be chosen, so nothing is set and the line says how to cap them
    capped, line = kernels.limit_process("AVX2", environ, AVX512_FLAGS, torch_imported=True)
    assert not capped and environ == {}
    assert "torch was imported before" in line and kernels.limit_assignments("AVX2") in line
    monkeypatch.setattr(kernels.platform, "machine", lambda: "aarch64")
    assert kernels.cpu_has("AVX2", AVX512_FLAGS) is False
    assert not kernels.limit_process("AVX2", environ, AVX512_FLAGS, torch_imported=False)[0] and environ == {}


def test_the_caps_set_are_named_in_one_order():
    assert kernels.set_limits({}) is None
    assert kernels.set_limits({"ONEDNN_MAX_CPU_ISA": "AVX2", "ATEN_CPU_CAPABILITY": "avx2", "HOME": "/"}) == \
        "ATEN_CPU_CAPABILITY=avx2 ONEDNN_MAX_CPU_ISA=AVX2"


@pytest.mark.skipif(kernels.cpu_has("AVX2") is not True, reason="the CPU has no AVX2 kernels to cap at")
def test_the_tiny_reproduction_caps_its_process_before_torch_and_the_fingerprint_records_it(tmp_path):
    """In a fresh process, as `thaw reproduce` runs: the preset's cap is set before torch is imported, torch
    then runs AVX2 kernels whatever the CPU's widest, and an evaluation's fingerprint names all three caps."""
    code = ("import json, sys\n"
            "from reproduce.app import Reproduction\n"
            f"line = Reproduction('tiny', {str(tmp_path / 'r')!r}).limit_kernels()\n"
            "import torch\n"
            "from harness.eval.fingerprint import device_fingerprint\n"
            "fp = device_fingerprint('cpu')\n"
            "print(json.dumps([line, torch.backends.cpu.get_cpu_capability(), fp['cpu_capability'], fp['cpu_limits']]))\n")
    env = {k: v for k, v in os.environ.items() if k not in kernels.LIMIT_VARIABLES}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    line, torch_isa, recorded, limits = json.loads(out.stdout.splitlines()[-1])
    assert line.startswith("CPU kernels: torch, MKL and oneDNN capped at AVX2")
    assert torch_isa == recorded == "AVX2" and limits == kernels.limit_assignments("AVX2")
    # --native-kernels: nothing capped, the CPU's own kernels
    code = ("from reproduce.app import Reproduction\n"
            f"print(Reproduction('tiny', {str(tmp_path / 'r')!r}, native_kernels=True).limit_kernels())\n"
            "import os; from harness.kernels import LIMIT_VARIABLES\n"
            "print([k for k in LIMIT_VARIABLES if k in os.environ])\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert out.stdout.split() == ["None", "[]"]
