"""`thaw env BENCHMARK`: build a benchmark's own environment and say how to run its client.

Each benchmark whose record names a `setup` module (harness.benchmarks.records) registers its own
verb there (`register_env`); this module only makes the group, so evaluation imports no
benchmark's setup code (the record names it as data, as it names the client).
"""

from __future__ import annotations

import importlib

from harness.benchmarks.records import RECORDS


def register(verbs) -> None:
    env = verbs.add_parser("env", help="separate Python environments for benchmarks with conflicting pins")
    env_verbs = env.add_subparsers(dest="env_verb", required=True)
    for record in RECORDS.values():
        if record.setup is not None:
            importlib.import_module(record.setup).register_env(env_verbs)
