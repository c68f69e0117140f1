"""`train.strategy: fsdp`: FSDP2 (`torch.distributed.fsdp.fully_shard`) for the student.

Every transformer block is its own shard unit (the backbone's, found through transformers'
`_no_split_modules`, and each DiT block of the action head), as is the token embedding; what is
left (vision patch embedding, merger, final norm, the head's small layers, the projector) belongs
to the root unit. Parameters, gradients and AdamW state are sharded over the ranks and stay
float32 (the master weights); with `train.precision: bf16` on CUDA each unit is all-gathered in
bfloat16 for compute and gradients are reduced in float32, alongside the same bf16 autocast DDP
uses, so both strategies compute the same thing.

Checkpoints hold the FULL state, gathered to rank 0, in exactly the layout a DDP or
single-process run writes (policy/model.safetensors and optimizer.pt keyed by parameter index),
not torch.distributed.checkpoint shards: the policy folder stays the single-file policy that
export, evaluation and resume read, a run resumes bit-identically on any world size or strategy,
and the gather costs one full copy on rank 0's host memory per checkpoint (48 GB for the 4B
student with AdamW), which a paper-scale node holds.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from harness.train.distributed import DistInfo


def available() -> bool:
    try:
        from torch.distributed.fsdp import fully_shard  # noqa: F401
    except ImportError:
        return False
    return True


def block_modules(policy: nn.Module) -> list[nn.Module]:
    """The modules sharded one by one: transformer blocks of the backbone and the head, the embedding."""
    vlm = policy.backbone.vlm
    names = set(getattr(vlm, "_no_split_modules", None) or [])
    blocks = [m for m in vlm.modules() if type(m).__name__ in names]
    blocks.append(vlm.get_input_embeddings())
    blocks += [m for m in policy.head.modules() if isinstance(m, policy.head.block_type)]  # either head kind
    return blocks


def shard(policy: nn.Module, info: DistInfo, precision: str) -> nn.Module:
    """Shard `policy` in place over the process group (every rank built it from the same seed)."""
    from torch.distributed.device_mesh import init_device_mesh
    from torch.distributed.fsdp import MixedPrecisionPolicy, fully_shard, register_fsdp_forward_method

    mesh = init_device_mesh(info.device.type, (info.world,))
    bf16 = precision == "bf16" and info.device.type == "cuda"  # CPU training computes in fp32 (as DDP)
    blocks_mp = MixedPrecisionPolicy(param_dtype=torch.bfloat16 if bf16 else None,
                                     reduce_dtype=torch.float32 if bf16 else None)
    # the root's inputs are the raw batch: its float actions/state are targets, never cast to bf16
    root_mp = MixedPrecisionPolicy(param_dtype=blocks_mp.param_dtype, reduce_dtype=blocks_mp.reduce_dtype,
                                   cast_forward_inputs=False)
    from harness.models.action_head import DiTBlock

    for block in block_modules(policy):
        fully_shard(block, mesh=mesh, mp_policy=blocks_mp)
        if isinstance(block, DiTBlock):  # sampling calls these, not forward: each gathers the block's weights
            for method in ("modulation", "context_kv", "step"):
                register_fsdp_forward_method(block, method)
    fully_shard(policy, mesh=mesh, mp_policy=root_mp)
    # validation samples actions through predict_action, not forward: it unshards the root too
    register_fsdp_forward_method(policy, "predict_action")
    return policy


def is_sharded(model: nn.Module) -> bool:
    try:
        from torch.distributed.fsdp import FSDPModule
    except ImportError:
        return False
    return isinstance(model, FSDPModule)


def local_param_bytes(model: nn.Module) -> int:
    """Bytes of parameters this process holds (its shards, for a sharded model)."""
    local = [p.to_local() if hasattr(p, "to_local") else p for p in model.parameters()]
    return sum(t.numel() * t.element_size() for t in local)


def _full_options(**kw):
    from torch.distributed.checkpoint.state_dict import StateDictOptions

    return StateDictOptions(full_state_dict=True, **kw)


def full_model_state(model: nn.Module) -> dict[str, torch.Tensor]:
    """Collective: the unsharded state dict on rank 0's CPU (empty on the other ranks)."""
    from torch.distributed.checkpoint.state_dict import get_model_state_dict

    return get_model_state_dict(model, options=_full_options(cpu_offload=True))


def load_model_state(model: nn.Module, state: dict[str, torch.Tensor]) -> None:
    """Every rank passes the full state dict (read from the checkpoint); each keeps its shard."""
    from torch.distributed.checkpoint.state_dict import set_model_state_dict

    set_model_state_dict(model, state, options=_full_options(strict=True))


def _param_order(model: nn.Module, optimizer: torch.optim.Optimizer) -> list[str]:
    """Parameter names in the optimizer's own order: index i of torch's state-dict layout."""
    names = {id(p): n for n, p in model.named_parameters()}
    return [names[id(p)] for g in optimizer.param_groups for p in g["params"]]


def full_optimizer_state(model: nn.Module, optimizer: torch.optim.Optimizer) -> dict[str, Any]:
    """Collective: the unsharded optimizer state on rank 0, in `optimizer.state_dict()`'s layout
    (parameters by index), so the file is the one a DDP run writes."""
    from torch.distributed.checkpoint.state_dict import get_optimizer_state_dict

    full = get_optimizer_state_dict(model, optimizer, options=_full_options(cpu_offload=True))
    if not full:
        return {}
    index = {n: i for i, n in enumerate(_param_order(model, optimizer))}
    return {"state": {index[n]: v for n, v in full["state"].items()},
            "param_groups": [{**g, "params": [index[n] for n in g["params"]]} for g in full["param_groups"]]}


def load_optimizer_state(model: nn.Module, optimizer: torch.optim.Optimizer, state: dict[str, Any]) -> None:
    """Every rank passes the full, index-keyed state (read from optimizer.pt); each keeps its shard."""
    from torch.distributed.checkpoint.state_dict import set_optimizer_state_dict

    order = _param_order(model, optimizer)
    fqn = {"state": {order[int(i)]: v for i, v in state["state"].items()},
           "param_groups": [{**g, "params": [order[int(i)] for i in g["params"]]} for g in state["param_groups"]]}
    set_optimizer_state_dict(model, optimizer, fqn, options=_full_options())


def grad_norm_value(norm: torch.Tensor) -> torch.Tensor:
    """clip_grad_norm_ over sharded gradients returns a replicated DTensor: its plain value."""
    return norm.full_tensor() if hasattr(norm, "full_tensor") else norm
