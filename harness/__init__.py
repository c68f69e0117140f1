"""harness: what one THAW run does."""

import atexit
import gc

# A process that has imported torch and transformers holds about 200k objects, and the
# interpreter's garbage collections at shutdown walk them: about 1 s on a CPU core before the
# process is gone (0.3 s with robosuite alone), paid by every `thaw` command, sweep job and
# worker. Frozen objects are not walked. This runs at exit, after the main thread and the
# non-daemon threads are done; objects in reference cycles are then left unfinalised, which
# Python does not promise to do at exit anyway.
atexit.register(gc.freeze)
