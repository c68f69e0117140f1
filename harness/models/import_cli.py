"""`thaw import starvla`: bring a StarVLA QwenGR00T checkpoint into this harness."""

from __future__ import annotations

import argparse

from harness.cli.args import subverbs


def cmd_import_starvla(args: argparse.Namespace) -> int:
    from harness.models import starvla_import as sv

    run = sv.locate(args.checkpoint)
    if args.backbone_only:
        out, family, n = sv.import_backbone(run, args.out, args.base_vlm)
        print(f"wrote the {family} backbone of {run.weights} ({n:,} tensors; action head not imported) to {out}; "
              f"train or initialise a policy from it with model.backbone.family={family} model.backbone.weights={out}")
        return 0
    done = sv.import_policy(run, args.out, args.base_vlm, args.dataset_key, args.action_bounds, args.state_norm,
                            args.preset)
    defaulted = f"; {len(done.defaulted)} head settings from QwenGR00T's defaults (policy.json lists them)" \
        if done.defaulted else ""
    print(f"wrote the released {sv.FRAMEWORK} policy of {run.weights} ({done.tensors:,} tensors: {done.family} "
          f"backbone + GR00T N1.5 head; statistics of '{done.dataset_key}', actions on {args.action_bounds} bounds"
          f"{defaulted}) to {done.folder}; evaluate it with thaw eval {done.folder}")
    return 0


def register(verbs) -> None:
    p = subverbs(verbs, "import", "convert checkpoints of other projects").add_parser(
        "starvla", help="a StarVLA QwenGR00T run (config, dataset statistics, steps_<N> weights) -> harness policy folder")
    p.add_argument("checkpoint", help="StarVLA run folder, its checkpoints/ folder, or a steps_<N>_pytorch_model file")
    p.add_argument("--out", required=True, help="folder to write")
    p.add_argument("--base-vlm", default=None,
                   help="local folder of the VLM the run fine-tuned (default: the run's framework.qwenvl.base_vlm)")
    p.add_argument("--backbone-only", action="store_true",
                   help="import the VL backbone alone (a model.backbone.weights folder), leaving GR00T's head behind")
    p.add_argument("--dataset-key", default=None,
                   help="which dataset of dataset_statistics.json un-normalises the actions (needed when it holds several)")
    p.add_argument("--action-bounds", choices=("q01_q99", "min_max"), default="q01_q99",
                   help="what a normalised action's [-1, 1] maps onto: q01_q99 (StarVLA's unnormalize_actions, the "
                        "default) or min_max (its 2025 LIBERO and RoboCasa-GR1 clients)")
    p.add_argument("--state-norm", choices=("min_max", "q01_q99", "mean_std", "none"), default="min_max",
                   help="how the state was normalised in training (default min_max; none passes raw state)")
    p.add_argument("--preset", default=None,
                   help="harness preset that frames what the checkpoint does not say: camera views, image size, the "
                        "benchmark sections of the written config.yaml (default: the built-in defaults)")
    p.set_defaults(func=cmd_import_starvla)
