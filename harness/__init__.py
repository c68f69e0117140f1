"""harness: what one THAW run does."""
