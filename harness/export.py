"""Export: the deployable policy is the undistilled architecture, parameter for parameter."""

from __future__ import annotations

from pathlib import Path

from harness.models.policy import QwenGR00T


def deployable(policy: QwenGR00T) -> QwenGR00T:
    """The same weights in a policy built without the alignment term (no projector).

    Loading strictly into the baseline architecture proves the graphs are identical.
    """
    baseline = QwenGR00T(policy.backbone, policy.cfg, align=None)
    baseline.head.load_state_dict(policy.head.state_dict(), strict=True)
    return baseline.eval()


def export_policy(source: str | Path, out: str | Path) -> Path:
    """Read a training checkpoint folder, write the deployable policy (projector dropped)."""
    from harness.eval.normalization import copy_normalization

    policy = QwenGR00T.from_pretrained(source)
    folder = policy.save_pretrained(out, deploy=True, extra={"exported_from": str(Path(source).resolve())})
    copy_normalization(source, folder)  # the deployed policy un-normalises its actions with these
    return folder
