"""Which kernels a backbone's forward actually ran through, observed rather than predicted.

transformers picks an implementation per call: Qwen3.5's gated delta-net layers call
`chunk_gated_delta_rule` and a causal depthwise convolution, which run through
flash-linear-attention (`fla`) and `causal-conv1d` when those are installed and the inputs are on
a device they support (CUDA), and otherwise through the reference PyTorch functions of the
model's own modeling file (with a one-time "falling back" warning). Attention runs through
whatever `config._attn_implementation` names (sdpa, eager, flash_attention_2, ...).

`observe_kernels` runs one call with a Python profile hook and reports, per kernel, whether the
reference functions ran, the package's code ran, or neither (a hub kernel took the call).
"""

from __future__ import annotations

import importlib.util
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from torch import nn

# kernel -> (the reference PyTorch functions transformers falls back to, the package import name,
# its distribution name on PyPI)
LINEAR_ATTENTION_KERNELS = {
    "chunk_gated_delta_rule": (("torch_chunk_gated_delta_rule", "torch_recurrent_gated_delta_rule"),
                               "fla", "flash-linear-attention"),
    "causal_conv1d": (("causal_conv1d_fn", "causal_conv1d_update"), "causal_conv1d", "causal-conv1d"),
}
REFERENCE = "torch reference"


def attention_implementations(hf_config) -> dict[str, str]:
    """`_attn_implementation` of the text and vision towers (what transformers dispatches attention to)."""
    out = {}
    for part in ("text_config", "vision_config"):
        sub = getattr(hf_config, part, None)
        if sub is not None:
            out[part.removesuffix("_config")] = str(getattr(sub, "_attn_implementation", None))
    return out


def _has_linear_attention(hf_config) -> bool:
    text = getattr(hf_config, "text_config", hf_config)
    return "linear_attention" in (getattr(text, "layer_types", None) or ())


def _package_dir(name: str) -> str | None:
    spec = importlib.util.find_spec(name)
    if spec is None or not spec.submodule_search_locations:
        return None
    return str(Path(next(iter(spec.submodule_search_locations))).resolve())


def observe_kernels(model: nn.Module, hf_config, call: Callable[[], Any]) -> dict[str, str]:
    """Run `call()` once and say which implementation each kernel of `model` ran through.

    Keys: `attention` (the configured implementation, per tower) and, for a model with linear
    attention layers, each of LINEAR_ATTENTION_KERNELS: the package's distribution name when its
    code ran, REFERENCE (with why) when transformers' PyTorch fallback ran, "not called" else."""
    impl = attention_implementations(hf_config)
    values = sorted(set(impl.values()))
    report = {"attention": values[0] if len(values) == 1 else ", ".join(f"{k} {v}" for k, v in impl.items())}
    if not _has_linear_attention(hf_config):
        call()
        return report
    modeling_files = {getattr(sys.modules.get(type(m).__module__), "__file__", None) for m in model.modules()}
    references = {name: kernel for kernel, (names, _, _) in LINEAR_ATTENTION_KERNELS.items() for name in names}
    packages = {kernel: _package_dir(pkg) for kernel, (_, pkg, _) in LINEAR_ATTENTION_KERNELS.items()}
    ran: dict[str, set[str]] = {kernel: set() for kernel in LINEAR_ATTENTION_KERNELS}
    thread = threading.get_ident()

    def profile(frame, event, arg):
        if event != "call" or threading.get_ident() != thread:
            return
        code = frame.f_code
        kernel = references.get(code.co_name)
        if kernel is not None and code.co_filename in modeling_files:
            ran[kernel].add(REFERENCE)
            return
        for kernel, root in packages.items():
            if root is not None and code.co_filename.startswith(root):
                ran[kernel].add("package")

    previous = sys.getprofile()
    sys.setprofile(profile)
    try:
        call()
    finally:
        sys.setprofile(previous)
    for kernel, (_, _, dist) in LINEAR_ATTENTION_KERNELS.items():
        if REFERENCE in ran[kernel]:
            why = "not installed" if packages[kernel] is None else "installed but not used for these inputs"
            report[kernel] = f"{REFERENCE} ({dist} {why})"
        elif "package" in ran[kernel]:
            report[kernel] = dist
        else:
            report[kernel] = "not called (a hub kernel, or no linear-attention layer ran)"
    return report


def format_kernels(report: dict[str, str]) -> str:
    return "kernels: " + " | ".join(f"{k}: {v}" for k, v in report.items())
