"""`thaw sweep plan|launch|status|retry|cancel|specs|bench-plan` (registered via thaw.commands)."""

from __future__ import annotations

from harness.errors import ThawError

DEFAULT_ROOT = "runs/sweeps"


def _targets(args) -> dict[str, str]:
    out = {}
    if getattr(args, "eval_stand_in", False):
        from sweeps.graph import STANDIN_TARGETS

        out["eval"] = STANDIN_TARGETS["eval"]
    for text in getattr(args, "target", None) or []:
        stage, sep, path = text.partition("=")
        if not sep or stage not in ("cache", "train", "eval", "aggregate") or ":" not in path:
            raise ThawError(f"--target '{text}' must look like STAGE=module:Class (stages: cache, train, eval, aggregate)")
        out[stage] = path
    return out


def _spec_and_targets(args):
    """The spec to plan (a dry run's own spec with --dry-scale, its tiny teachers built) and targets."""
    targets = _targets(args)
    if not getattr(args, "dry_scale", False):
        return args.spec, targets
    from sweeps.dry import prepare

    targets = {"eval": "sweeps.dry:DryEval", **targets}
    return str(prepare(args.spec, args.root, getattr(args, "profile", "local"), targets)), targets


def cmd_plan(args) -> int:
    from sweeps.launch import plan
    from sweeps.status import plan_table

    spec_ref, targets = _spec_and_targets(args)
    spec, cells, _, graph = plan(spec_ref, args.profile, args.root, targets)
    print(plan_table(spec, cells, graph))
    return 0


def cmd_launch(args) -> int:
    from sweeps.launch import launch

    spec_ref, targets = _spec_and_targets(args)
    r = launch(spec_ref, args.profile, args.root, targets)
    before = ", ".join(f"{n} {s}" for s, n in sorted(r["before"].items()))
    print(f"sweep {r['sweep']}: {r['cells']} cells, {r['nodes']} jobs ({before}); "
          f"submitted {len(r['submitted'])} to {r['backend']}"
          + (f" (runner pid {r['runner_pid']})" if r["runner_pid"] else "") + f"; manifest {r['dir']}/manifest.json")
    return 0


def cmd_status(args) -> int:
    from sweeps.launch import current_states
    from sweeps.status import status_table

    manifest, states = current_states(args.sweep, args.root)
    print(status_table(manifest, states))
    return 0


def cmd_retry(args) -> int:
    from sweeps.launch import retry

    r = retry(args.sweep, args.root)
    print(f"sweep {r['sweep']}: retrying {len(r['retried'])} failed/blocked stages; submitted {len(r['submitted'])}")
    return 0


def cmd_cancel(args) -> int:
    from sweeps.launch import cancel

    r = cancel(args.sweep, args.root)
    print(f"sweep {r['sweep']}: cancelled ({', '.join(r['cancelled']) or 'nothing live'})")
    return 0


def cmd_specs(args) -> int:
    from sweeps.spec import list_specs, load_spec

    for name in list_specs():
        s = load_spec(name)
        print(f"{name:<16} table {s.table or '-':<7} {s.description}")
    return 0


def cmd_bench_plan(args) -> int:
    from sweeps.timing import bench_plan

    for n in args.cells:
        print(bench_plan(n, args.root))
    return 0


def register(verbs) -> None:
    p = verbs.add_parser("sweep", help="plan, launch and follow sweeps of runs (local or SLURM)")
    sub = p.add_subparsers(dest="sweep_verb", required=True, metavar="VERB")

    def common(q, with_spec=True):
        if with_spec:
            q.add_argument("spec", help="a sweep spec: a name under sweeps/specs (see `thaw sweep specs`) or a YAML path")
        q.add_argument("--root", default=DEFAULT_ROOT, help=f"where sweeps and the results store live ({DEFAULT_ROOT})")

    def targets(q):
        q.add_argument("--profile", default="local", help="cluster profile: local (default), slurm, or a YAML path")
        q.add_argument("--eval-stand-in", action="store_true",
                       help="evaluate with the deterministic stand-in (sweeps.standins) instead of harness.eval")
        q.add_argument("--target", action="append", metavar="STAGE=module:Class", help="replace a stage's job")
        q.add_argument("--dry-scale", action="store_true",
                       help="run the spec as its dry run, SPEC-dry: everything the paper fixes kept, sizes shrunk "
                            "(tiny models of the same family, tiny teachers with the paper's D_t, 2 steps, 1 episode "
                            "per task); its runs are tagged dry_run and never fill a real table row")

    q = sub.add_parser("plan", help="print the cells of a spec as a table (nothing is written)")
    common(q)
    targets(q)
    q.set_defaults(func=cmd_plan)
    q = sub.add_parser("launch", help="submit what is neither done nor running, then exit")
    common(q)
    targets(q)
    q.set_defaults(func=cmd_launch)
    for name, fn, text in (("status", cmd_status, "a table per cell and stage, with the log of each failure"),
                           ("retry", cmd_retry, "resubmit the failed stages (and what they block)"),
                           ("cancel", cmd_cancel, "cancel every queued or running job of a sweep")):
        q = sub.add_parser(name, help=text)
        q.add_argument("sweep", help="the sweep's name (or its spec)")
        common(q, with_spec=False)
        q.set_defaults(func=fn)
    q = sub.add_parser("specs", help="list the shipped sweep specs")
    q.set_defaults(func=cmd_specs)
    q = sub.add_parser("bench-plan", help="time planning, manifest writing and launch bookkeeping for large grids")
    q.add_argument("--cells", type=int, nargs="+", default=[100, 1000, 10_000], help="grid sizes (100 1000 10000)")
    q.add_argument("--root", default=None, help="folder for the manifest (default: a temp folder)")
    q.set_defaults(func=cmd_bench_plan)
