"""harness: what one THAW run does."""

from harness import heap

heap.freeze_at_exit()
