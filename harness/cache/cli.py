"""`thaw cache merge|verify|info|bench`: the offline teacher-feature cache.

`thaw cache build` runs a teacher, so the teachers package registers it (harness.teachers.cli) into
the same verb group: the cache package never imports teacher code, and training reads caches
without it.
"""

from __future__ import annotations

import json
from pathlib import Path

from harness.cli.args import add_config_args, layer_arg, positive_int, subverbs
from harness.errors import ThawError


def cmd_cache_merge(args) -> int:
    from harness.cache import merge_caches

    out = Path(args.out)
    shard_dir = out.parent / f"{out.name}.shards"
    shards = sorted(shard_dir.glob("shard-*")) if shard_dir.is_dir() else []
    if not shards:
        raise ThawError(f"no shards under {shard_dir}; build them with `thaw cache build {out} --shard I/N`")
    merge_caches(shards, out)
    if not args.keep_shards:
        import shutil

        shutil.rmtree(shard_dir)
    print(info_line(out))
    return 0


def info_line(folder) -> str:
    from harness.cache import FeatureCache

    c = FeatureCache.open(folder)
    return (f"{folder}: {len(c)} rows x {len(c.views)} views ({', '.join(c.views)}) x D_t={c.teacher_dim} "
            f"{c.meta['dtype']}, teacher {c.fingerprint.get('teacher')} layer {c.fingerprint.get('layer')}")


def cmd_cache_info(args) -> int:
    from harness.cache import FeatureCache

    c = FeatureCache.open(args.out)
    size = c.meta["features_bytes"] + c.meta["index_bytes"]
    print(info_line(args.out) + f", {size / 2**20:.1f} MiB")
    print(json.dumps(c.fingerprint, indent=2, sort_keys=True))
    return 0


def cmd_cache_verify(args) -> int:
    import numpy as np

    from harness.cache import FeatureCache

    c = FeatureCache.open(args.out)
    c.verify()
    expected = {}
    for item in args.expect:
        key, sep, value = item.partition("=")
        if not sep:
            raise ThawError(f"--expect takes FIELD=VALUE, got '{item}'")
        expected[key] = layer_arg(value)
    covered = ""
    if args.dataset:
        from harness.data.dataset import dataset_from_args, dataset_identity, dataset_keys

        cfg, ds = dataset_from_args(args)
        name, version = dataset_identity(cfg.data.dataset)
        expected.update(dataset=name, dataset_version=version, views=list(cfg.model.views))
        c.check(expected)
        keys = dataset_keys(ds)
        have = c.contains(keys[:, 0], keys[:, 1])
        if not have.all():
            t, b = keys[np.argmax(~have)]
            raise ThawError(f"cache {args.out} misses {int((~have).sum())} of {len(keys)} dataset frames, "
                            f"first: trajectory {t}, base index {b}")
        covered = f", covers all {len(keys)} frames of {cfg.data.dataset}"
    else:
        c.check(expected)
    print(f"ok: {args.out}: checksums match{covered}" + (f", fingerprint matches {sorted(expected)}" if expected else ""))
    return 0


def cmd_cache_bench(args) -> int:
    from harness.cache.timing import read_throughput

    # default: the paper's teacher widths, Cosmos3-Nano (4096) and V-JEPA2-AC (1024)
    for dim in args.dim or (4096, 1024):
        print(read_throughput(rows=args.rows, views=args.views, dim=dim, batch_size=args.batch_size,
                              lookups=args.lookups, folder=args.folder))
    return 0


def cache_verbs(verbs):
    """`thaw cache ...`: this package's verbs and `build`, which the teachers package adds."""
    return subverbs(verbs, "cache", "the offline teacher-feature cache: build, merge, verify, info, bench")


def register(verbs) -> None:
    cv = cache_verbs(verbs)
    p = cv.add_parser("merge", help="merge OUT.shards/* into OUT")
    p.add_argument("out")
    p.add_argument("--keep-shards", action="store_true")
    p.set_defaults(func=cmd_cache_merge)

    p = cv.add_parser("verify", help="checksums, fingerprint fields, and coverage of a dataset")
    add_config_args(p)
    p.add_argument("out")
    p.add_argument("--dataset", help="check coverage of (and identity with) this dataset")
    p.add_argument("--expect", action="append", default=[], metavar="FIELD=VALUE", help="e.g. teacher=cosmos3-nano")
    p.set_defaults(func=cmd_cache_verify)

    p = cv.add_parser("info", help="rows, views, D_t, dtype, size, fingerprint")
    p.add_argument("out")
    p.set_defaults(func=cmd_cache_info)

    p = cv.add_parser("bench", help="lookup throughput vs reading the same rows from a raw numpy.memmap")
    p.add_argument("--rows", type=int, default=50_000)
    p.add_argument("--views", type=int, default=2)
    p.add_argument("--dim", type=int, action="append", help="D_t (repeatable; default 4096 and 1024)")
    p.add_argument("--batch-size", type=positive_int, default=256)
    p.add_argument("--lookups", type=int, default=100_000, help="random keys read in total")
    p.add_argument("--folder", help="where to write the benchmark cache (default: a temp folder)")
    p.set_defaults(func=cmd_cache_bench)
