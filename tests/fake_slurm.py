"""A fake SLURM for the default test suite: `sbatch`, `squeue`, `sacct`, `scontrol` and `scancel` as
small executables over one JSON state file, answering in the formats the sweep engine and submitit
parse, recording every call and every submitted batch script, and failing on demand.

    fake = FakeSlurm(tmp_path); fake.install(monkeypatch)     # the commands first on PATH
    fake.finish("123_0") / fake.set_state("123_1", "FAILED") / fake.fail("sbatch", "error: ...")

Jobs do not run: a test completes a node by writing its done marker (what a finished stage writes)
and moving its job to COMPLETED, as a cluster would. What SLURM itself does that the engine relies on
is kept: `--hold` until `scontrol release`, array tasks expanded by `squeue -r`, `aftercorr` and
`afterok` children cancelled (DependencyNeverSatisfied) under `--kill-on-invalid-dep=yes` when their
parent fails, finished jobs gone from the queue but kept by sacct.

Run as a script (`python fake_slurm.py sbatch ARGS...`) it is one of the commands.
"""

from __future__ import annotations

import fcntl
import json
import os
import re
import shutil
import sys
from contextlib import contextmanager
from pathlib import Path

# srun only has to exist: submitit looks for it to tell it is on a SLURM cluster; jobs never run here
COMMANDS = ("sbatch", "squeue", "sacct", "scontrol", "scancel", "srun")
LIVE = ("PENDING", "RUNNING", "REQUEUED")
STATE_ENV = "FAKE_SLURM_DIR"


@contextmanager
def _state(folder: Path):
    """The state, read and written back under an exclusive lock (commands may run concurrently)."""
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / "lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        path = folder / "state.json"
        state = json.loads(path.read_text()) if path.is_file() else {"next_id": 1000, "jobs": {}, "calls": [],
                                                                    "fail": {}}
        yield state
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(state, indent=1))
        tmp.replace(path)


def _directives(script: str) -> dict[str, str]:
    out = {}
    for line in script.splitlines():
        m = re.match(r"#SBATCH\s+--([\w-]+)(?:[= ](.*))?$", line.strip())
        if m:
            out[m.group(1)] = (m.group(2) or "").strip()
    return out


def _elements(job: dict) -> list[str]:
    return list(job["states"])


def _find(state: dict, element: str) -> tuple[dict, str] | None:
    """(job, element id) for '123' (a plain job) or '123_4' (an array task)."""
    base = element.partition("_")[0]
    job = state["jobs"].get(base)
    if job is None:
        return None
    if element in job["states"]:
        return job, element
    return None


def _cascade(state: dict) -> None:
    """Children whose dependency can no longer be met leave the queue (--kill-on-invalid-dep=yes)."""
    changed = True
    while changed:
        changed = False
        for job in state["jobs"].values():
            dep = job.get("dependency") or ""
            kind, _, ids = dep.partition(":")
            if not ids:
                continue
            for element, st in job["states"].items():
                if st not in LIVE:
                    continue
                if kind == "aftercorr":
                    index = element.partition("_")[2]
                    parents = [f"{a}_{index}" if index else a for a in ids.split(":")]
                else:
                    parents = [p for a in ids.split(":") for p in _parent_elements(state, a)]
                bad = [p for p in parents if state_of(state, p) in ("FAILED", "CANCELLED", "TIMEOUT", "OUT_OF_MEMORY")]
                if bad:
                    job["states"][element] = "CANCELLED"
                    job.setdefault("reasons", {})[element] = "DependencyNeverSatisfied"
                    changed = True


def _parent_elements(state: dict, job_id: str) -> list[str]:
    if "_" in job_id:
        return [job_id]
    job = state["jobs"].get(job_id)
    return _elements(job) if job else []


def state_of(state: dict, element: str) -> str | None:
    found = _find(state, element)
    return found[0]["states"][found[1]] if found else None


def _sbatch(state: dict, args: list[str], folder: Path) -> int:
    test_only = "--test-only" in args
    script_path = Path([a for a in args if not a.startswith("-")][-1])
    script = script_path.read_text()
    fail = state["fail"].get("sbatch-test" if test_only else "sbatch")
    if fail:
        print(f"sbatch: {fail}", file=sys.stderr)
        return 1
    d = _directives(script)
    if test_only:
        print(f"sbatch: Job {state['next_id']} to start at 2026-01-01T00:00:00 using {d.get('cpus-per-task', 1)} "
              "processors on nodes node-a100 in partition gpu_a100", file=sys.stderr)
        return 0
    job_id = str(state["next_id"])
    state["next_id"] += 1
    array = d.get("array")
    if array:
        m = re.match(r"(\d+)-(\d+)", array)
        indices = range(int(m.group(1)), int(m.group(2)) + 1) if m else [int(array.split("%")[0])]
        elements = [f"{job_id}_{i}" for i in indices]
    else:
        elements = [job_id]
    (folder / "scripts").mkdir(exist_ok=True)
    shutil.copyfile(script_path, folder / "scripts" / f"{job_id}.sh")
    state["jobs"][job_id] = {"name": d.get("job-name", ""), "held": "hold" in d, "dependency": d.get("dependency"),
                             "states": {e: "PENDING" for e in elements}, "array": array}
    _cascade(state)
    # printed once the state is written; `sbatch-hang` (seconds) first: a launcher killed mid-call
    state.setdefault("_out", []).append(f"Submitted batch job {job_id}")
    return 0


def _squeue(state: dict, args: list[str]) -> int:
    if state["fail"].get("squeue"):
        print(f"squeue: {state['fail']['squeue']}", file=sys.stderr)
        return 1
    fmt = args[args.index("-o") + 1] if "-o" in args else "%i|%T"
    for job in state["jobs"].values():
        for element, st in job["states"].items():
            if st not in LIVE:
                continue
            reason = "JobHeldUser" if job["held"] else ("Dependency" if job.get("dependency") else "None")
            fields = {"i": element, "j": job["name"], "T": "PENDING" if st == "REQUEUED" else st, "r": reason}
            print(re.sub(r"%(\w)", lambda m, f=fields: str(f.get(m.group(1), "")), fmt))
    return 0


def _sacct(state: dict, args: list[str]) -> int:
    if state["fail"].get("sacct"):
        print(f"sacct: {state['fail']['sacct']}", file=sys.stderr)
        return 1
    wanted = args[args.index("-j") + 1].split(",") if "-j" in args else None
    for job in state["jobs"].values():
        for element, st in job["states"].items():
            if wanted is None or element in wanted or element.partition("_")[0] in wanted:
                print(f"{element}|{st}|node-a100" if "NodeList" in " ".join(args) else f"{element}|{st}")
    return 0


def _scontrol(state: dict, args: list[str]) -> int:
    if args[:1] == ["release"]:
        if state["fail"].get("scontrol"):
            print(f"scontrol: {state['fail']['scontrol']}", file=sys.stderr)
            return 1
        for job_id in args[1:]:
            if job_id in state["jobs"]:
                state["jobs"][job_id]["held"] = False
        return 0
    if args[:2] == ["show", "node"]:
        print(f"NodeName={args[2]} NodeAddr=127.0.0.1 State=IDLE")
        return 0
    if args[:1] == ["requeue"]:
        for element in args[1].split(","):
            found = _find(state, element)
            if found:
                found[0]["states"][found[1]] = "REQUEUED"
        return 0
    print(f"scontrol: unsupported: {' '.join(args)}", file=sys.stderr)
    return 1


def _scancel(state: dict, args: list[str]) -> int:
    for element in args:
        job = state["jobs"].get(element.partition("_")[0])
        if job is None:
            continue
        for e, st in job["states"].items():
            if (e == element or element == e.partition("_")[0]) and st in LIVE:
                job["states"][e] = "CANCELLED"
    _cascade(state)
    return 0


def main(argv: list[str]) -> int:
    folder = Path(os.environ[STATE_ENV])
    command, args = Path(argv[0]).name, argv[1:]
    with _state(folder) as state:
        state["calls"].append([command, *args])
        rc = {"sbatch": lambda: _sbatch(state, args, folder), "squeue": lambda: _squeue(state, args),
              "sacct": lambda: _sacct(state, args), "scontrol": lambda: _scontrol(state, args),
              "scancel": lambda: _scancel(state, args), "srun": lambda: 0}[command]()
        out, hang = state.pop("_out", []), float(state["fail"].get("sbatch-hang") or 0)
    if out and hang:
        import time

        time.sleep(hang)
    for line in out:
        print(line)
    return rc


class FakeSlurm:
    """The test side: install the commands, look at what was called and submitted, move jobs on."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self.bin = self.folder / "bin"

    def install(self, monkeypatch) -> FakeSlurm:
        self.bin.mkdir(parents=True, exist_ok=True)
        for name in COMMANDS:
            exe = self.bin / name
            exe.write_text(f"#!/bin/sh\nexec {sys.executable} {Path(__file__).resolve()} {name} \"$@\"\n")
            exe.chmod(0o755)
        monkeypatch.setenv(STATE_ENV, str(self.folder / "slurm"))
        monkeypatch.setenv("PATH", f"{self.bin}{os.pathsep}{os.environ['PATH']}")
        return self

    def state(self) -> dict:
        path = self.folder / "slurm" / "state.json"
        return json.loads(path.read_text()) if path.is_file() else {"jobs": {}, "calls": [], "fail": {}}

    def calls(self, command: str | None = None) -> list[list[str]]:
        return [c for c in self.state()["calls"] if command is None or c[0] == command]

    def script(self, job_id: str) -> str:
        return (self.folder / "slurm" / "scripts" / f"{str(job_id).partition('_')[0]}.sh").read_text()

    def jobs(self) -> dict[str, dict]:
        return self.state()["jobs"]

    def _edit(self, fn) -> None:
        with _state(self.folder / "slurm") as state:
            fn(state)

    def set_state(self, element: str, st: str) -> None:
        def edit(state):
            job, e = _find(state, str(element))
            job["states"][e] = st
            _cascade(state)
        self._edit(edit)

    def fail(self, command: str, message: str | None) -> None:
        def edit(state):
            state["fail"][command] = message
        self._edit(edit)

    def finish(self, element: str, done_file: str | Path, result=None) -> None:
        """What a stage job that succeeds leaves: its done marker, and COMPLETED in the accounting."""
        done = Path(done_file)
        done.parent.mkdir(parents=True, exist_ok=True)
        done.write_text(json.dumps({"result": result, "key": done.name}))
        self.set_state(element, "COMPLETED")


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
