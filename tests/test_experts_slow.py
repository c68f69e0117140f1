"""Each scripted expert succeeds on >= 95% of 50 seeded episodes (minutes: marked slow)."""

import pytest

from harness.data.timing import expert_success
from harness.sim import TASKS


@pytest.mark.slow
@pytest.mark.parametrize("task", list(TASKS))
def test_expert_success_rate(task):
    (row,) = expert_success((task,), episodes=50, progress=False)
    assert row["rate"] >= 0.95, row
