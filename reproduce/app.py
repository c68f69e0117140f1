"""`thaw reproduce`: the whole recipe on a laptop, as a sweep through the engine's local profile.

An application on top of the packages: it calls their Python functions (data generation and
teacher training in harness, the sweep engine, the analysis and the table writers), so what it
depends on is in its imports, and it sits above all of them (`reproduce -> paper_tables, analysis,
sweeps, harness`).

Stages (each idempotent; `stages.json` records which finished and how long they took, so an
interrupted run resumes at the first unfinished one and `--fresh` starts over):

    demos        the student's few scripted demonstrations of the evaluated tasks (`thaw data generate`)
    corpus       the teachers' "elsewhere": play rollouts of every task at several noise levels, kept
                 whatever their outcome, from initial states the demonstrations never use
                 (`thaw data generate --kind play`); the student never trains on them
    teachers     the world model and the same-size control teacher, trained on the corpus
                 (`thaw teacher train`)
    sweep        teacher caches of the demonstrations -> baseline / distilled-WM / distilled-control
                 students x training seeds -> evaluation seeds x device slots -> per-cell aggregates,
                 all as one sweep spec launched on the local profile (the path a SLURM run takes)
    perturbed    every checkpoint evaluated once more under a perturbation (same EvalJob); a
                 preset without a perturbation records the stage as skipped
    analysis     tables, figures, training curves and the one-page report (Markdown + HTML)

"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import time
from pathlib import Path
from typing import Any

import yaml
from tqdm import tqdm

from harness.errors import ThawError
from harness.io import atomic_write_json, atomic_write_text

STAGES = ("demos", "corpus", "teachers", "sweep", "perturbed", "analysis")
VARIANTS = {  # label -> (align.weight, teacher); the report compares each to the first
    "baseline": (0.0, None),
    "distilled-wm": (0.5, "thaw-wm"),
    "distilled-control": (0.5, "thaw-control"),
}


@dataclasses.dataclass(frozen=True)
class Budget:
    """How much of everything a reproduce preset runs."""

    tasks: tuple[str, ...]
    demos_per_task: int  # the student's demonstrations of each evaluated task
    corpus_per_task: int  # the teachers' play episodes of each task
    corpus_max_steps: int  # step cap of a play episode
    demo_workers: int
    teacher_steps: int
    student_steps: int
    student_lr: float
    train_seeds: tuple[int, ...]
    eval_seeds: tuple[int, ...]
    device_slots: tuple[str, ...]
    episodes_per_task: int
    max_steps: int | None
    perturbation: str | None = "camera"  # None: no perturbed stage
    description: str = ""

# The corpus is generated with its own seed, so its initial states are not the demonstrations'
# (nor the evaluation's, whose episodes are seeded by the eval seed).
CORPUS_SEED = 1


BUDGETS = {
    # Sizes chosen by measurement on 2 cores (docs/miniature.md says why); the
    # paired CI's width, not the outcome, is what they were chosen for.
    "tiny": Budget(tasks=("lift", "stack", "can-to-bin"), demos_per_task=8, corpus_per_task=6, corpus_max_steps=60,
                   demo_workers=2, teacher_steps=300, student_steps=900, student_lr=1e-3, train_seeds=(0, 1),
                   eval_seeds=(0, 1), device_slots=("local-a",), episodes_per_task=4, max_steps=None,
                   perturbation=None, description="the default: about 18 minutes on 2 CPU cores"),
    "quick": Budget(tasks=("lift",), demos_per_task=3, corpus_per_task=2, corpus_max_steps=30, demo_workers=2,
                    teacher_steps=20, student_steps=8, student_lr=3e-4, train_seeds=(0,), eval_seeds=(0, 1),
                    device_slots=("local-a",), episodes_per_task=1, max_steps=12,
                    description="a smoke run of every stage, a few minutes (the test suite runs it)"),
}


class Reproduction:
    def __init__(self, budget_name: str, out: str | Path):
        if budget_name not in BUDGETS:
            raise ThawError(f"unknown reproduce preset '{budget_name}'; choose one of {', '.join(BUDGETS)}")
        self.name, self.b = budget_name, BUDGETS[budget_name]
        self.progress = True  # the stages' own bars (run() sets it)
        self.out = Path(out).resolve()
        self.data = self.out / "data" / "tabletop-mini"
        self.corpus = self.out / "data" / "tabletop-mini-play"
        self.teachers = {"thaw-wm": self.out / "teachers" / "world-model",
                         "thaw-control": self.out / "teachers" / "control"}
        self.sweeps = self.out / "sweeps"
        self.sweep_name = f"reproduce-{budget_name}"
        self.results = self.sweeps / "results"  # the store every sweep under this root shares
        self.state_file = self.out / "stages.json"

    # ---- stages -------------------------------------------------------------------------------
    def demos(self) -> None:
        from harness.config import load_config
        from harness.data.generate import GenerateSpec, generate

        spec = GenerateSpec.from_config(load_config("tiny"), self.b.tasks, self.b.demos_per_task, None)
        generate(self.data, spec, workers=self.b.demo_workers, progress=self.progress)

    def corpus_stage(self) -> None:
        from harness.config import load_config
        from harness.data.generate import GenerateSpec, generate

        spec = GenerateSpec.from_config(load_config("tiny"), None, self.b.corpus_per_task, CORPUS_SEED, kind="play",
                                        max_steps=self.b.corpus_max_steps)  # every task of the suite
        generate(self.corpus, spec, workers=self.b.demo_workers, progress=self.progress)

    def teachers_stage(self) -> None:
        from harness.config import load_config
        from harness.data.dataset import dataset_from_config
        from harness.teachers.world_model import train_teacher

        cfg = load_config("tiny", overrides=[f"data.dataset={self.corpus}"])
        for name, folder in self.teachers.items():
            if (folder / "config.json").is_file() or (folder / "model.safetensors").is_file():
                continue  # trained by an earlier, interrupted run
            kind = "world" if name == "thaw-wm" else "control"
            train_teacher(cfg, dataset_from_config(cfg), folder, kind=kind, steps=self.b.teacher_steps,
                          progress=self.progress)

    def spec(self) -> dict[str, Any]:
        b = self.b
        return {
            "name": self.sweep_name,
            "description": f"thaw reproduce --preset {self.name}: baseline vs world-model vs control teacher",
            "study": "reproduce",
            "base": "tiny",
            "set": {"data.benchmark": "tabletop-mini", "data.dataset": str(self.data), "train.steps": b.student_steps,
                    "train.lr": b.student_lr,
                    "train.checkpoint_every": max(b.student_steps // 2, 1), "align.teacher_dim": 64,
                    "eval.episodes_per_task": b.episodes_per_task, "eval.max_steps": b.max_steps,
                    "eval.tasks": list(b.tasks), "track.wandb": "disabled"},
            "axes": {
                "variant": {"align.weight": [w for w, _ in VARIANTS.values()],
                            "align.teacher": [t for _, t in VARIANTS.values()], "labels": list(VARIANTS)},
                "train.seed": list(b.train_seeds),
            },
            "protocol": {"seeds": list(b.eval_seeds), "device_slots": list(b.device_slots)},
            "teachers": {name: {"weights": str(folder)} for name, folder in self.teachers.items()},
        }

    def sweep(self, progress: bool) -> None:
        from sweeps.launch import find_manifest, launch, retry
        from sweeps.state import node_states

        spec_path = atomic_write_text(self.out / "sweep.yaml", yaml.safe_dump(self.spec(), sort_keys=False))
        launch(str(spec_path), "local", str(self.sweeps))
        _, manifest = find_manifest(self.sweep_name, self.sweeps)
        if any(s["state"] == "failed" for s in node_states(manifest, self.sweeps).values()):
            retry(self.sweep_name, str(self.sweeps))  # this re-run is the user's retry of what failed before
        bar = tqdm(desc="  sweep jobs", unit="job", disable=not progress, dynamic_ncols=True, leave=False)
        while True:
            _, manifest = find_manifest(self.sweep_name, self.sweeps)
            states = node_states(manifest, self.sweeps)
            done = sum(s["state"] == "done" for s in states.values())
            bar.total = len(states)
            bar.n = done
            bar.refresh()
            failed = [(k, s) for k, s in states.items() if s["state"] == "failed"]
            if failed:
                key, s = failed[0]
                raise ThawError(f"sweep job {key} failed (log: {s.get('log', '?')}); fix and re-run `thaw reproduce`")
            if done == len(states):
                break
            if not any(s["state"] in ("running", "pending", "not-submitted") for s in states.values()):
                raise ThawError(f"sweep {self.sweep_name} stalled: {sorted({s['state'] for s in states.values()})}")
            time.sleep(1.0)
        bar.close()

    def trained_runs(self) -> list[tuple[dict[str, Any], Path]]:
        """(config, run folder) of every trained student of the sweep."""
        from sweeps.launch import find_manifest

        _, manifest = find_manifest(self.sweep_name, self.sweeps)
        out = []
        for node in manifest["nodes"].values():
            if node["stage"] == "train":
                out.append((node["kwargs"]["config"], Path(node["kwargs"]["run_dir"])))
        return out

    def perturbed(self) -> None:
        from harness.eval import EvalJob

        if self.b.perturbation is None:
            return
        seed, slot = self.b.eval_seeds[0], self.b.device_slots[0]
        for config, run_dir in self.trained_runs():
            cfg = json.loads(json.dumps(config))
            cfg["eval"]["perturbation"] = self.b.perturbation
            tags = {"study": "reproduce", "perturbation": self.b.perturbation}
            EvalJob(cfg, str(run_dir), seed, slot, str(self.results), tags)()

    def analysis(self) -> None:
        from analysis.curves import plot_curves
        from analysis.load import load_results
        from analysis.report import Group, recipe_report
        from paper_tables.cli import FORMATS, write_tables
        from paper_tables.figures import write_figures
        from paper_tables.specs import TABLES
        from reproduce.conclusion import HALF_WIDTH_TARGET, conclusions

        reports = self.out / "report"
        figures = reports / "figures"
        res = load_results(self.results)
        write_tables(res, reports / "tables", list(TABLES.values()), list(FORMATS))
        write_figures(res, figures)
        runs = [str(d) for _, d in sorted(self.trained_runs(), key=lambda x: str(x[1]))]
        plot_curves(runs, figures / "training_curves")
        state = self.state()
        skipped = {"perturbed"} if self.b.perturbation is None else set()  # the note says it was not run
        times = [(k, state[k]["seconds"]) for k in STAGES if "seconds" in state.get(k, {}) and k not in skipped]
        atomic_write_json(reports / "stage_times.json", times)
        def filters(w: float, t: str | None, perturbation: str) -> tuple[str, ...]:
            return (f"align.weight={w:g}", f"eval.perturbation={perturbation}", *([f"align.teacher={t}"] if t else ()))

        b = self.b
        groups = [Group(label, filters(w, t, "none")) for label, (w, t) in VARIANTS.items()]
        compare = [(label, "baseline") for label in list(VARIANTS)[1:]] + [("distilled-wm", "distilled-control")]
        if b.perturbation:
            groups += [Group(f"{label} ({b.perturbation})", filters(w, t, b.perturbation))
                       for label, (w, t) in VARIANTS.items()]
            compare += [(f"{label} ({b.perturbation})", f"baseline ({b.perturbation})") for label in list(VARIANTS)[1:]]
        corpus = self._corpus_info()
        perturbed = (f", and once under the '{b.perturbation}' perturbation" if b.perturbation else
                     "; no perturbed evaluation in this preset")
        note = (f"thaw reproduce --preset {self.name}: {len(b.tasks)} task(s) ({', '.join(b.tasks)}); the student "
                f"trains on {b.demos_per_task} scripted demonstrations per task, {b.student_steps} steps at lr {b.student_lr:g} x "
                f"{len(b.train_seeds)} training seed(s); the teachers train {b.teacher_steps} steps on a play corpus "
                f"of {self._corpus_summary(corpus)} the student never sees; evaluated with {b.episodes_per_task} episode(s) "
                f"per task under {len(b.eval_seeds)} eval seed(s) x {len(b.device_slots)} device slot(s){perturbed}.")
        if len(b.device_slots) == 1:
            note += (" One device slot: slots on one machine would be one replicate (same hardware, same episodes), "
                     "so the device factor is not measured here; it needs two kinds of hardware (the slurm "
                     "profile's slots).")
        res = load_results(self.results)
        summary = conclusions(res, {g.label: g for g in groups}, self._lacks(corpus),
                              target=HALF_WIDTH_TARGET if self.name == "tiny" else None)
        shown = [(figures / "training_curves.png", "training losses of every student")]
        spread = figures / "seed_device_spread.png"
        if spread.is_file():
            shown.append((spread, "success of every protocol run, by eval seed and device slot"))
        rep = recipe_report(res, groups, f"THAW reproduction ({self.name})", stage_times=[tuple(t) for t in times],
                            figures=shown, notes=[note, self._teacher_summary()], compare=compare, summary=summary)
        rep.write(reports)

    def _corpus_info(self) -> dict[str, Any]:
        return json.loads((self.corpus / "meta" / "info.json").read_text())

    def _corpus_summary(self, info: dict[str, Any]) -> str:
        return f"{info['total_episodes']} episodes ({info['total_frames']} frames, every task of the suite)"

    def _teacher_summary(self) -> str:
        saved = {name: json.loads((folder / "teacher.json").read_text()) for name, folder in self.teachers.items()}
        wm, control = saved["thaw-wm"]["metrics"], saved["thaw-control"]["metrics"]
        k = saved["thaw-wm"]["config"]["horizon"]
        return (f"On {wm['heldout_frames']} held-out corpus frames the world model predicts the frame {k} steps ahead "
                f"with MSE {wm['heldout_future_mse']:.5f}, against {wm['heldout_copy_present']:.5f} for copying the "
                f"present frame ({wm['heldout_future_mse'] / wm['heldout_copy_present']:.2f}x); the control teacher "
                f"reconstructs the present frame (held-out MSE {control['heldout_loss']:.5f}) and never sees a future one.")

    def _lacks(self, info: dict[str, Any]) -> str:
        from harness.teachers.world_model import load_world_model

        frames = info["total_frames"]
        params = sum(t.numel() for t in load_world_model(self.teachers["thaw-wm"]).parameters())
        return (f"the teacher is a {params:,}-parameter frame predictor trained on {frames} frames of play in the "
                "same scenes, not a video world model pretrained on large-scale video; the student is a ~1M-parameter "
                "randomly initialised backbone, not a pretrained VLM; and both train for minutes on a CPU. A null "
                "result here says the mechanism does not show at this scale, not that it fails at the paper's.")

    # ---- bookkeeping ----------------------------------------------------------------------------
    def state(self) -> dict[str, dict[str, Any]]:
        return json.loads(self.state_file.read_text()) if self.state_file.is_file() else {}

    def publish(self, folder: Path) -> None:
        """Copy the report (Markdown, HTML, PNG figures, stage times, tables) to e.g. docs/."""
        from harness.io import atomic_dir

        src = self.out / "report"
        figures = [src / "figures" / f"{n}.png" for n in ("training_curves", "seed_device_spread")]
        files = [*src.glob("report.*"), src / "stage_times.json", *(f for f in figures if f.is_file()),
                 *(src / "tables").glob("*.md")]
        with atomic_dir(folder) as tmp:
            for f in files:
                dest = tmp / f.relative_to(src)
                dest.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(f, dest)

    def run(self, fresh: bool = False, progress: bool = True, log=print, publish: str | Path | None = None
            ) -> dict[str, Any]:
        if fresh and self.out.exists():
            from sweeps.launch import cancel

            try:
                cancel(self.sweep_name, str(self.sweeps))
            except ThawError:
                pass  # nothing launched yet
            shutil.rmtree(self.out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.progress = progress
        # bars that leave `disable` to tqdm read TQDM_DISABLE: those of the jobs the sweep starts (they
        # inherit it) and of the evaluations here; the stages above are told directly
        saved = os.environ.get("TQDM_DISABLE")
        if not progress:
            os.environ["TQDM_DISABLE"] = "1"
        try:
            return self._run_stages(log, publish)
        finally:  # as it was before this run
            if saved is None:
                os.environ.pop("TQDM_DISABLE", None)
            else:
                os.environ["TQDM_DISABLE"] = saved

    def _run_stages(self, log, publish: str | Path | None) -> dict[str, Any]:
        progress = self.progress
        stages = [("demos", self.demos), ("corpus", self.corpus_stage), ("teachers", self.teachers_stage), ("sweep", lambda: self.sweep(progress)),
                  ("perturbed", self.perturbed), ("analysis", self.analysis)]
        log(f"thaw reproduce --preset {self.name} -> {self.out} ({self.b.description})")
        bar = tqdm(total=len(stages), desc="reproduce", unit="stage", disable=not progress, dynamic_ncols=True)
        for i, (name, fn) in enumerate(stages, 1):
            state = self.state()
            if state.get(name, {}).get("done"):
                log(f"[{i}/{len(stages)}] {name}: already done ({state[name]['seconds']:.1f} s earlier)")
                bar.update(1)
                continue
            t0 = time.perf_counter()
            fn()
            seconds = time.perf_counter() - t0
            state = self.state()
            state[name] = {"done": True, "seconds": seconds}
            atomic_write_json(self.state_file, state)
            log(f"[{i}/{len(stages)}] {name}: done in {seconds:.1f} s")
            bar.update(1)
        bar.close()
        if publish is not None:
            self.publish(Path(publish))
        total = sum(v["seconds"] for v in self.state().values())
        log(f"report: {self.out / 'report' / 'report.md'} (and report.html); stages took {total:.1f} s in all")
        return {"out": str(self.out), "report": str(self.out / "report" / "report.md"), "stages": self.state()}
