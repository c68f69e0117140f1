"""A policy call that failed: the episode it was for ends as an error, and the evaluation goes on.

A policy that raises, a server that replies with an error, a connection that is lost or a reply
that does not come in time says nothing about the task: the episode waiting for that answer is
recorded with end reason `policy_error` (the policy in this process) or `server_error` (a policy
served over the network), counted apart from failures (harness.results.ERROR_REASONS), and the
next episode runs. A policy that keeps failing is no transient fault, though: after `LIMIT`
failed calls in a row the run stops, its finished episodes kept for a re-run to resume.

Only the standard library: the benchmark clients, which run without the harness's dependencies,
share it with `thaw eval`.
"""

from __future__ import annotations

from dataclasses import dataclass

LIMIT = 3  # failed calls in a row that stop a run


@dataclass(frozen=True)
class PolicyFailure:
    """Sent to an episode in place of its chunk (picklable: env workers receive it over a pipe)."""

    reason: str  # "policy_error" | "server_error"
    detail: str


def describe(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"[:300]


class FailureStreak:
    """Counts failed policy calls in a row; `failed` turns one into the episode's PolicyFailure,
    or re-raises it once there were `limit` in a row."""

    def __init__(self, limit: int = LIMIT):
        self.limit, self.run = limit, 0

    def ok(self) -> None:
        self.run = 0

    def failed(self, exc: BaseException, reason: str, what: str = "policy call") -> PolicyFailure:
        self.run += 1
        if self.run >= self.limit:
            raise exc
        return PolicyFailure(reason, f"{what} failed: {describe(exc)}")
