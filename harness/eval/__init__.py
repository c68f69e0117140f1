"""Evaluation: rollouts, records, the seeds x device-slots protocol, shards, workers, the policy server.

The sweep engine needs only `EvalJob` and `protocol_runs`; `evaluate` is the function behind both
`thaw eval` and EvalJob. Heavy imports (torch, robosuite) happen inside the functions that need them.
"""

from harness.eval.job import EvalJob
from harness.eval.protocol import protocol_runs


def evaluate(*args, **kwargs):
    from harness.eval.runner import evaluate as _evaluate

    return _evaluate(*args, **kwargs)


__all__ = ["EvalJob", "evaluate", "protocol_runs"]
