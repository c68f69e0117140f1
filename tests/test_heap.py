"""harness.heap: the collector paused while long-lived objects are built, and frozen at exit."""

import gc
import subprocess
import sys

from harness.heap import no_collections, thaw


def test_no_collections_pauses_the_collector_and_restores_it_as_it_was():
    assert gc.isenabled()
    with no_collections():
        assert not gc.isenabled()
        with no_collections():
            assert not gc.isenabled()
        assert not gc.isenabled()  # the inner block does not resume what the outer one paused
    assert gc.isenabled()
    gc.disable()
    try:
        with no_collections():
            pass
        assert not gc.isenabled()  # a collector paused by its caller stays paused
    finally:
        gc.enable()
    try:
        with no_collections():
            raise KeyError("x")
    except KeyError:
        pass
    assert gc.isenabled()


def test_then_freeze_keeps_what_was_built_out_of_the_walks_until_thawed():
    before = gc.get_freeze_count()
    with no_collections(then_freeze=True):
        built = [{"layer": i} for i in range(1000)]  # tracked containers, as a loaded policy's are
    try:
        assert gc.isenabled() and gc.get_freeze_count() >= before + len(built)
    finally:
        thaw()
    assert gc.get_freeze_count() == 0
    try:
        with no_collections(then_freeze=True):
            raise OSError("weights unreadable")
    except OSError:
        pass
    assert gc.isenabled() and gc.get_freeze_count() > 0  # frozen all the same: the caller's thaw undoes it
    thaw()


def test_a_process_that_imported_harness_freezes_its_objects_at_exit():
    # atexit runs handlers last-in first-out: one registered before harness's import runs after its freeze
    code = ("import atexit, gc\n"
            "atexit.register(lambda: print('frozen at exit:', gc.get_freeze_count() > 0))\n"
            "import harness\n"
            "print('frozen before exit:', gc.get_freeze_count() > 0)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.splitlines() == ["frozen before exit: False", "frozen at exit: True"]
