"""`thaw cache build|merge|verify|info|bench`: the offline teacher-feature cache.

Building a cache runs a teacher (imported only inside `cmd_cache_build`); the cache package itself
never imports one, so training reads caches without teacher code.
"""

from __future__ import annotations

import json
from pathlib import Path

from harness.cli.args import add_config_args, dataset_from_args, layer_arg, positive_int
from harness.errors import ThawError


def cmd_cache_build(args) -> int:
    import torch

    from harness.teachers.extract import build_cache, dataset_identity, parse_shard, with_clips
    from harness.teachers.registry import check_layer, load_teacher

    shard = parse_shard(args.shard)
    # the layer against the teacher's depth first (its config only): a layer it does not have is refused
    # before the dataset is opened (which may record a foreign dataset's digests) or anything is built
    check_layer(args.teacher, args.weights, layer_arg(args.layer))
    if args.device != "cpu" and not torch.cuda.is_available():
        raise ThawError(f"--device {args.device} requested but torch sees no CUDA device")
    cfg, ds = dataset_from_args(args)
    out = Path(args.out)
    teacher = load_teacher(args.teacher, args.weights, cfg.model.views, layer=layer_arg(args.layer),
                           clip_frames=args.clip_frames)
    if args.force:  # only once the teacher is known to load: a refused build keeps the old cache
        import shutil

        from harness.teachers.extract import shard_folder

        shutil.rmtree(shard_folder(out, shard), ignore_errors=True)
    teacher.to(args.device)
    name, version = dataset_identity(cfg.data.dataset)
    folder = build_cache(out, teacher, with_clips(ds, teacher.info.clip_frames), cfg.model.views, dataset=name,
                         dataset_version=version, dtype=args.dtype, batch_size=args.batch_size,
                         chunk_size=args.chunk_size, shard=shard)
    if shard[1] > 1:
        print(f"shard {shard[0]}/{shard[1]} done: {folder}; when all are, run `thaw cache merge {out}`")
    else:
        print(_info_line(folder))
    return 0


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
    print(_info_line(out))
    return 0


def _info_line(folder) -> str:
    from harness.cache import FeatureCache

    c = FeatureCache.open(folder)
    return (f"{folder}: {len(c)} rows x {len(c.views)} views ({', '.join(c.views)}) x D_t={c.teacher_dim} "
            f"{c.meta['dtype']}, teacher {c.fingerprint.get('teacher')} layer {c.fingerprint.get('layer')}")


def cmd_cache_info(args) -> int:
    from harness.cache import FeatureCache

    c = FeatureCache.open(args.out)
    size = c.meta["features_bytes"] + c.meta["index_bytes"]
    print(_info_line(args.out) + f", {size / 2**20:.1f} MiB")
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
        from harness.teachers.extract import dataset_identity, dataset_keys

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
    from harness.cache.bench import read_throughput

    # default: the paper's teacher widths, Cosmos3-Nano (4096) and V-JEPA2-AC (1024)
    for dim in args.dim or (4096, 1024):
        print(read_throughput(rows=args.rows, views=args.views, dim=dim, batch_size=args.batch_size,
                              lookups=args.lookups, folder=args.folder))
    return 0


def register(verbs) -> None:
    from harness.teachers.registry import TEACHERS

    names = ", ".join(TEACHERS)
    cache = verbs.add_parser("cache", help="the offline teacher-feature cache: build, merge, verify, info, bench")
    cv = cache.add_subparsers(dest="cache_verb", required=True, metavar="ACTION")
    p = cv.add_parser("build", help="run a teacher over the dataset once and write the cache (resumable, shardable)")
    add_config_args(p)
    p.add_argument("out", help="cache folder")
    p.add_argument("--teacher", required=True, help=names)
    p.add_argument("--weights", required=True, help="teacher folder (from_pretrained / thaw teacher train)")
    p.add_argument("--layer", help="where to read (default: the paper's layer for the teacher)")
    p.add_argument("--clip-frames", type=int, default=1, help="frames of history for video teachers")
    p.add_argument("--dataset", help="LeRobot dataset folder (default: data.dataset of the config)")
    p.add_argument("--image-size", type=positive_int, help="frame size the teacher sees (default: model.image_size)")
    p.add_argument("--dtype", default="float16", choices=("float16", "float32"))
    p.add_argument("--batch-size", type=positive_int, default=16)
    p.add_argument("--chunk-size", type=positive_int, default=256, help="frames per committed chunk (resume granularity)")
    p.add_argument("--shard", default="0/1", help="I/N: build shard I of N (then `thaw cache merge`)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--force", action="store_true", help="discard an existing or unfinished build first")
    p.set_defaults(func=cmd_cache_build)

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
