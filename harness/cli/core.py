"""`thaw presets` and `thaw config`: the named presets and a resolved config."""

from __future__ import annotations

import argparse

import yaml

from harness.cli.args import add_config_args, load_from_args


def cmd_presets(args: argparse.Namespace) -> int:
    from harness.config import list_presets

    presets = list_presets()
    width = max(map(len, presets))
    for name, description in presets.items():
        print(f"{name:<{width}}  {description}")
    return 0


def cmd_config(args: argparse.Namespace) -> int:
    from harness.config import config_to_dict

    print(yaml.safe_dump(config_to_dict(load_from_args(args)), sort_keys=False), end="")
    return 0


def register(verbs) -> None:
    p = verbs.add_parser("presets", help="list named presets, one line each")
    p.set_defaults(func=cmd_presets)

    p = verbs.add_parser("config", help="print the resolved config of a preset + overrides")
    add_config_args(p)
    p.set_defaults(func=cmd_config)
