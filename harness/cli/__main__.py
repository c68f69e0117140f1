"""`python -m harness.cli ...` is `thaw ...`."""

import sys

from harness.cli import main

sys.exit(main())
