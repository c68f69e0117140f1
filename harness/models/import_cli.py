"""`thaw import starvla`: bring a StarVLA QwenGR00T checkpoint into this harness."""

from __future__ import annotations

import argparse

from harness.cli.args import subverbs


def cmd_import_starvla(args: argparse.Namespace) -> int:
    from harness.models import starvla_import as sv

    run = sv.locate(args.checkpoint)
    if not args.backbone_only:
        # the whole policy: every key must map; GR00T N1.5's head keys do not, and the first is named
        sv.split_state(sv.load_state(run.weights), backbone_only=False)
    out, family, n = sv.import_backbone(run, args.out, args.base_vlm)
    print(f"wrote the {family} backbone of {run.weights} ({n:,} tensors; action head not imported) to {out}; "
          f"train or initialise a policy from it with model.backbone.family={family} model.backbone.weights={out}")
    return 0


def register(verbs) -> None:
    p = subverbs(verbs, "import", "convert checkpoints of other projects").add_parser(
        "starvla", help="a StarVLA QwenGR00T run (config, dataset statistics, steps_<N> weights) -> harness folder")
    p.add_argument("checkpoint", help="StarVLA run folder, its checkpoints/ folder, or a steps_<N>_pytorch_model file")
    p.add_argument("--out", required=True, help="folder to write")
    p.add_argument("--base-vlm", default=None,
                   help="local folder of the VLM the run fine-tuned (default: the run's framework.qwenvl.base_vlm)")
    p.add_argument("--backbone-only", action="store_true",
                   help="import the VL backbone alone (a model.backbone.weights folder), leaving GR00T's head behind")
    p.set_defaults(func=cmd_import_starvla)
