"""Argument helpers every verb shares: a config from --preset/--config/overrides, nested verb
groups that several packages add to (`thaw bench ...`), and the common typed arguments."""

from __future__ import annotations

import argparse


def add_config_args(p: argparse.ArgumentParser, preset_default: str | None = "tiny") -> None:
    p.add_argument("--preset", default=preset_default, help=f"named preset (see `thaw presets`; default {preset_default})")
    p.add_argument("--config", dest="config_file", help="YAML file layered over the preset")
    p.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="dotted overrides, e.g. train.steps=200")


def load_from_args(args: argparse.Namespace):
    """The RunConfig named by `--preset`, `--config` and the overrides of `add_config_args`."""
    from harness.config import load_config

    return load_config(args.preset, args.config_file, args.overrides)


def layer_arg(text: str | None):
    """A layer given on the command line: an index, or a name ("final", "predictor_norm")."""
    if text is None:
        return None
    return int(text) if text.lstrip("-").isdigit() else text


def subverbs(verbs, name: str, help: str, metavar: str = "ACTION"):
    """The sub-verbs of `thaw NAME`, made by the first package that adds one (so `thaw bench latency`,
    `thaw bench train-step` and `thaw bench eval` can come from three packages)."""
    groups = verbs.__dict__.setdefault("_thaw_groups", {})
    if name not in groups:
        parser = verbs.add_parser(name, help=help)
        groups[name] = parser.add_subparsers(dest=f"{name}_verb", required=True, metavar=metavar)
    return groups[name]


def bench_verbs(verbs):
    """`thaw bench ...`: the benchmarks that print figures, added to by several packages."""
    return subverbs(verbs, "bench", "benchmarks that print figures", "BENCH")


def _whole(text: str, least: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < least:
        raise argparse.ArgumentTypeError(f"must be >= {least}, got {value}")
    return value


def positive_int(text: str) -> int:
    """An argparse type: a whole number >= 1 (a count of episodes, iterations, rows per batch)."""
    return _whole(text, 1)


def nonnegative_int(text: str) -> int:
    """An argparse type: a whole number >= 0 (a seed, an index)."""
    return _whole(text, 0)


def positive_float(text: str) -> float:
    """An argparse type: a finite number > 0 (a learning rate, a gain, a time limit in seconds)."""
    import math

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value


def open_unit(text: str) -> float:
    """An argparse type: a number strictly between 0 and 1 (a power, a significance level)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0 < value < 1:
        raise argparse.ArgumentTypeError(f"must be between 0 and 1 (exclusive), got {value:g}")
    return value


class CountsThenOverrides(argparse.Action):
    """`--workers 1 2 train.steps=3`: a list option (nargs="+") would swallow the KEY=VALUE overrides
    that follow it; this one keeps the counts and hands the overrides on to `args.overrides`."""

    def __call__(self, parser, namespace, values, option_string=None):
        overrides = [v for v in values if "=" in v]
        counts = []
        for v in values:
            if "=" not in v:
                try:
                    counts.append(positive_int(v))
                except argparse.ArgumentTypeError as exc:
                    parser.error(f"argument {option_string}: {exc}")
        if not counts:
            parser.error(f"argument {option_string}: give at least one count, e.g. {option_string} 1 2")
        setattr(namespace, self.dest, counts)
        namespace.overrides = [*(getattr(namespace, "overrides", None) or []), *overrides]
