"""`thaw reproduce`: the whole recipe on a laptop, as a sweep through the engine's local profile.

An application on top of the packages: it calls their Python functions (data generation and
teacher training in harness, the sweep engine, the analysis and the table writers), so what it
depends on is in its imports, and it sits above all of them (`reproduce -> paper_tables, analysis,
sweeps, harness`).

Stages (each idempotent; `stages.json` records which finished, what each was made from and how
long it took, so an interrupted run resumes at the first unfinished one and `--fresh` starts over).
A finished stage whose inputs have changed since (a preset with more training seeds or episodes, a
new code version's sizes) runs again: the sweep keeps every job whose own inputs are unchanged, so
only the new students train; a data stage whose settings changed is refused in one line, since
its folder holds the old data:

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

import contextlib
import dataclasses
import json
import os
import platform
import shutil
import time
from pathlib import Path
from typing import Any

import yaml
from tqdm import tqdm

from harness.errors import ThawError
from harness.io import atomic_write_json, atomic_write_text, read_json_file
from reproduce.compare import RUNS_CSV

STAGES = ("demos", "corpus", "teachers", "sweep", "perturbed", "analysis")
VARIANTS = {  # label -> (align.weight, teacher); the report compares each to the first
    "baseline": (0.0, None),
    "distilled-wm": (0.5, "thaw-wm"),
    "distilled-control": (0.5, "thaw-control"),
}


@dataclasses.dataclass(frozen=True)
class Preset:
    """A reproduce preset: the config preset that holds every size it runs (so `thaw config --preset
    NAME` shows the whole reproduction), and what it is for."""

    config: str
    description: str
    target: bool = False  # the report checks the CI's width against HALF_WIDTH_TARGET
    workers: int = 2  # simulator processes generating the data: how it runs, never what it makes
    # the instruction set every CPU kernel is capped at (harness.kernels): a published report's figures
    # repeat bit for bit only on its kernels, and a CPU with wider ones runs them capped. None: the CPU's own
    cpu_kernels: str | None = None


PRESETS = {
    # Sizes chosen by measurement on 2 cores (docs/miniature.md says why); the
    # paired CI's width, not the outcome, is what they were chosen for.
    "tiny": Preset("tiny", "the default: the miniature of the paper's comparison", target=True, cpu_kernels="AVX2"),
    "quick": Preset("tiny-quick", "a smoke run of every stage, a few minutes (the test suite runs it)"),
}


class Reproduction:
    def __init__(self, budget_name: str, out: str | Path, train_seeds: tuple[int, ...] | None = None,
                 native_kernels: bool = False):
        from harness.config import load_config

        if budget_name not in PRESETS:
            raise ThawError(f"unknown reproduce preset '{budget_name}'; choose one of {', '.join(PRESETS)}")
        self.name, self.preset = budget_name, PRESETS[budget_name]
        # train_seeds: some of the preset's students only (the seeds are independent of each other, so a
        # run of a few checks those seeds' published runs); validated as the preset's own field is
        self.cfg = load_config(self.preset.config)
        self.preset_seeds = self.cfg.reproduce.train_seeds
        if train_seeds is not None:
            self.cfg = load_config(self.preset.config,
                                   overrides=[f"reproduce.train_seeds=[{','.join(map(str, train_seeds))}]"])
        self.r = self.cfg.reproduce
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
        self.heartbeat_s = 30.0  # how often a running stage's time so far is written to stages.json
        self.native_kernels = native_kernels
        self._kernels_note: str | None = None

    def limit_kernels(self) -> str | None:
        """Cap this process's CPU kernels (and its stages' processes') at the preset's, before anything
        imports torch: the published report's figures repeat only on its kernels. -> the line saying
        what runs (None: the preset runs the CPU's own). Called again, it says the same."""
        from harness import kernels

        if self._kernels_note is None and self.preset.cpu_kernels and not self.native_kernels:
            self._kernels_note = kernels.limit_process(self.preset.cpu_kernels)[1]
        return self._kernels_note

    def _seeds_note(self) -> str:
        """Where --train-seeds ran other students than the preset's, said wherever the preset is named."""
        if self.r.train_seeds == self.preset_seeds:
            return ""
        return (f"training seeds {', '.join(map(str, self.r.train_seeds))} only (--train-seeds; the preset's are "
                f"{', '.join(map(str, self.preset_seeds))})")

    # ---- stages -------------------------------------------------------------------------------
    @property
    def tasks(self) -> tuple[str, ...]:
        """The evaluated tasks (eval.tasks, else data.tasks, else the suite's), which the demos cover."""
        from harness.sim.registry import get_benchmark

        names = self.cfg.eval.tasks or self.cfg.data.tasks
        return tuple(t.name for t in get_benchmark(self.cfg.data.benchmark).resolve_tasks(names))

    def demos(self) -> None:
        from harness.data.generate import GenerateSpec, generate

        spec = GenerateSpec.from_config(self.cfg, self.tasks, None, None)
        generate(self.data, spec, workers=self.preset.workers, progress=self.progress)

    def corpus_stage(self) -> None:
        from harness.data.generate import GenerateSpec, generate

        # every task of the suite, from the corpus' own seed
        spec = GenerateSpec.from_config(self.cfg, self._suite(), self.r.corpus_episodes_per_task, self.r.corpus_seed,
                                        kind="play", max_steps=self.r.corpus_max_steps)
        generate(self.corpus, spec, workers=self.preset.workers, progress=self.progress)

    def _suite(self) -> tuple[str, ...]:
        from harness.sim.registry import get_benchmark

        return tuple(t.name for t in get_benchmark(self.cfg.data.benchmark).resolve_tasks(()))

    def teachers_stage(self) -> None:
        from harness.data.dataset import dataset_from_config
        from harness.teachers.world_model import train_teacher

        cfg = dataclasses.replace(self.cfg, data=dataclasses.replace(self.cfg.data, dataset=str(self.corpus)))
        for name, folder in self.teachers.items():
            if (folder / "config.json").is_file() or (folder / "model.safetensors").is_file():
                continue  # trained by an earlier, interrupted run
            kind = "world" if name == "thaw-wm" else "control"
            train_teacher(cfg, dataset_from_config(cfg), folder, kind=kind, horizon=self.r.teacher_horizon,
                          steps=self.r.teacher_steps, seed=self.r.teacher_seed, warp=self.r.teacher_warp,
                          progress=self.progress)

    def teacher_dim(self) -> int:
        """D_t of the trained teachers (both the same size by construction)."""
        saved = json.loads((self.teachers["thaw-wm"] / "teacher.json").read_text())["config"]
        from harness.teachers.world_model import WorldModelConfig

        return WorldModelConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in saved.items()}).dim

    def spec(self) -> dict[str, Any]:
        # every size comes from the preset; what is set here is where things are (the datasets, the
        # teachers), D_t (a fact of the trained teachers) and that nothing is mirrored to wandb
        return {
            "name": self.sweep_name,
            "description": f"thaw reproduce --preset {self.name}: baseline vs world-model vs control teacher",
            "study": "reproduce",
            "base": self.preset.config,
            "set": {"data.dataset": str(self.data), "eval.tasks": list(self.tasks),
                    "align.teacher_dim": self.teacher_dim(), "track.wandb": "disabled"},
            "axes": {
                "variant": {"align.weight": [w for w, _ in VARIANTS.values()],
                            "align.teacher": [t for _, t in VARIANTS.values()], "labels": list(VARIANTS)},
                "train.seed": list(self.r.train_seeds),
            },
            "protocol": {"seeds": list(self.cfg.eval.seeds), "device_slots": list(self.cfg.eval.device_slots)},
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

        perturbation = self.r.perturbation
        if perturbation is None:
            return
        seed, slot = self.cfg.eval.seeds[0], self.cfg.eval.device_slots[0]
        for config, run_dir in self.trained_runs():
            cfg = json.loads(json.dumps(config))
            cfg["eval"]["perturbation"] = perturbation
            tags = {"study": "reproduce", "perturbation": perturbation}
            EvalJob(cfg, str(run_dir), seed, slot, str(self.results), tags)()

    def arm_labels(self, configs: list[dict[str, Any]]) -> list[str]:
        """"baseline, seed 0" for each run config: the arm (VARIANTS) and the training seed."""
        by_setting = {(w, t): label for label, (w, t) in VARIANTS.items()}
        out = []
        for c in configs:
            arm = by_setting.get((float(c["align"]["weight"]), c["align"]["teacher"] if c["align"]["weight"] else None),
                                 f"align.weight={c['align']['weight']:g}")
            out.append(f"{arm}, seed {int(c['train']['seed'])}")
        return out

    def analysis(self) -> None:
        from analysis.curves import plot_curves
        from analysis.load import load_results
        from analysis.plots import seed_device_spread
        from analysis.report import Group, recipe_report
        from paper_tables.cli import FORMATS, write_tables
        from paper_tables.figures import write_figures
        from paper_tables.specs import TABLES
        from reproduce.conclusion import HALF_WIDTH_TARGET, conclusions

        started = time.perf_counter()
        reports = self.out / "report"
        figures = reports / "figures"
        res = load_results(self.results)
        write_tables(res, reports / "tables", list(TABLES.values()), list(FORMATS))
        write_figures(res, figures)
        trained = sorted(self.trained_runs(), key=lambda x: str(x[1]))
        # every student by its full folder, labelled by arm and training seed (their folders all end in "train")
        plot_curves([str(d) for _, d in trained], figures / "training_curves",
                    labels=self.arm_labels([c for c, _ in trained]))
        spread = self._spread_frame(res)
        if not spread.empty:  # the paper's figure, but each checkpoint named by its arm and training seed
            seed_device_spread(spread, figures / "seed_device_spread", labels=self._checkpoint_labels(res))
        atomic_write_text(reports / RUNS_CSV, self.runs_table(res).to_csv(index=False))
        state = self.state()
        r = self.r
        skipped = {"perturbed"} if r.perturbation is None else set()  # the note says it was not run
        # (an analysis run again is this stage: its earlier time is added to this run's below)
        times = [(k, state[k]["seconds"]) for k in STAGES
                 if "seconds" in state.get(k, {}) and k not in skipped and k != "analysis"]

        def filters(w: float, t: str | None, perturbation: str) -> tuple[str, ...]:
            return (f"align.weight={w:g}", f"eval.perturbation={perturbation}", *([f"align.teacher={t}"] if t else ()))

        cfg, tasks = self.cfg, self.tasks
        groups = [Group(label, filters(w, t, "none")) for label, (w, t) in VARIANTS.items()]
        compare = [(label, "baseline") for label in list(VARIANTS)[1:]] + [("distilled-wm", "distilled-control")]
        if r.perturbation:
            groups += [Group(f"{label} ({r.perturbation})", filters(w, t, r.perturbation))
                       for label, (w, t) in VARIANTS.items()]
            compare += [(f"{label} ({r.perturbation})", f"baseline ({r.perturbation})") for label in list(VARIANTS)[1:]]
        corpus = self._corpus_info()
        perturbed = (f", and once under the '{r.perturbation}' perturbation" if r.perturbation else
                     "; no perturbed evaluation in this preset")
        slots = cfg.eval.device_slots
        note = (f"thaw reproduce --preset {self.name} (every size below is `thaw config --preset {self.preset.config}`): "
                f"{len(tasks)} task(s) ({', '.join(tasks)}); the student trains on {cfg.data.episodes_per_task} "
                f"scripted demonstrations per task, {cfg.train.steps} steps at lr {cfg.train.lr:g} x "
                f"{len(r.train_seeds)} training seed(s); the teachers train {r.teacher_steps} steps on a play corpus "
                f"of {self._corpus_summary(corpus)} the student never sees; evaluated with {cfg.eval.episodes_per_task} "
                f"episode(s) per task under {len(cfg.eval.seeds)} eval seed(s) x {len(slots)} device slot(s){perturbed}."
                + (f" Here {seeds_note}." if (seeds_note := self._seeds_note()) else ""))
        if len(slots) == 1:
            note += (" One device slot: slots on one machine would be one replicate (same hardware, same episodes), "
                     "so the device factor is not measured here; it needs two kinds of hardware (the slurm "
                     "profile's slots).")
        summary = conclusions(res, {g.label: g for g in groups}, self._lacks(corpus),
                              target=HALF_WIDTH_TARGET if self.preset.target else None)
        shown = [(figures / "training_curves.png", "training losses of every student, by arm and training seed")]
        if (figures / "seed_device_spread.png").is_file():
            shown.append((figures / "seed_device_spread.png",
                          "success of every protocol run, by checkpoint (arm, training seed), eval seed and device slot"))
        teacher = [self._teacher_summary()]
        probe = self._probe_summary()
        if probe:
            teacher.append(probe)
        teacher.append(environment_summary(res.evals))
        # this stage's own time so far, so the table's total is every stage's: all that is left after
        # this point is writing the files
        times.append(("analysis", (state.get("analysis") or {}).get("seconds", 0.0) + time.perf_counter() - started))
        atomic_write_json(reports / "stage_times.json", times)
        rep = recipe_report(res, groups, f"THAW reproduction ({self.name})", stage_times=[tuple(t) for t in times],
                            figures=shown, notes=[note, *teacher], compare=compare, summary=summary)
        rep.write(reports)

    def _spread_frame(self, res) -> Any:
        from paper_tables.fill import scores_for

        flat = scores_for(res).reset_index()
        return flat.dropna(subset=["avg"]) if "avg" in flat else flat

    def runs_table(self, res) -> Any:
        """One row per protocol run and task: arm, training seed, eval seed, device slot, perturbation,
        episodes, successes and every episode's outcome in episode order ("x" success, "." failure: not
        a number a CSV reader would parse). The
        report's figures are sums of these rows, so a run of any subset of the training seeds can be
        checked against the published ones row by row (tests/test_reproduce_published.py)."""
        import pandas as pd

        labels = self._checkpoint_labels(res)
        ev = res.evals.set_index("run_id")
        rows = []
        for (run, task), g in res.episodes.sort_values("episode").groupby(["run_id", "task"], sort=False):
            e = ev.loc[run]
            arm, _, seed = labels[str(e["checkpoint_id"])].rpartition(", seed ")
            rows.append({"arm": arm, "train_seed": int(seed), "eval_seed": int(e["eval_seed"]),
                         "device_slot": str(e["device_slot"]), "perturbation": str(e.get("eval.perturbation", "none")),
                         "task": task, "episodes": len(g), "successes": int(g["success"].sum()),
                         "outcomes": "".join("x" if s else "." for s in g["success"])})
        cols = ["arm", "train_seed", "eval_seed", "device_slot", "perturbation", "task", "episodes", "successes",
                "outcomes"]
        return pd.DataFrame(rows, columns=cols).sort_values(cols[:6], kind="stable").reset_index(drop=True)

    def _checkpoint_labels(self, res) -> dict[str, str]:
        """checkpoint id -> "arm, seed s": a checkpoint is one arm's student of one training seed."""
        evals = res.evals.drop_duplicates("checkpoint_id")
        configs = [{"align": {"weight": row["align.weight"], "teacher": row["align.teacher"]},
                    "train": {"seed": row["train.seed"]}} for _, row in evals.iterrows()]
        return dict(zip(evals["checkpoint_id"].astype(str), self.arm_labels(configs), strict=True))

    def _corpus_info(self) -> dict[str, Any]:
        return json.loads((self.corpus / "meta" / "info.json").read_text())

    def _corpus_summary(self, info: dict[str, Any]) -> str:
        return f"{info['total_episodes']} episodes ({info['total_frames']} frames, every task of the suite)"

    def _teacher_summary(self) -> str:
        saved = {name: json.loads((folder / "teacher.json").read_text()) for name, folder in self.teachers.items()}
        wm, control = saved["thaw-wm"]["metrics"], saved["thaw-control"]["metrics"]
        k = saved["thaw-wm"]["config"]["horizon"]
        views = wm.get("heldout_views", {})  # per view since the teacher reports it
        each = ", ".join(f"{v} {m['future_mse'] / m['copy_present']:.2f}x" for v, m in views.items())
        return (f"On {wm['heldout_frames']} held-out corpus frames the world model predicts the frame {k} steps ahead "
                f"with MSE {wm['heldout_future_mse']:.5f}, against {wm['heldout_copy_present']:.5f} for copying the "
                f"present frame ({wm['heldout_future_mse'] / wm['heldout_copy_present']:.2f}x"
                f"{'; ' + each if each else ''}); the control teacher "
                f"reconstructs the present frame (held-out MSE {control['heldout_loss']:.5f}) and never sees a future one.")

    def probe(self) -> dict[str, Any] | None:
        """Held-out R^2 of a linear probe of the moved object's position `teacher_horizon` steps ahead, from
        each teacher's features and from the baseline student's own (harness.teachers.probe), on the
        corpus frames the teachers held out; None where the corpus records no object positions."""
        from harness.data.dataset import dataset_from_config
        from harness.eval.policies import resolve_checkpoint
        from harness.models.policy import QwenGR00T
        from harness.teachers import probe as p
        from harness.teachers.world_model import load_world_model, split_episodes

        cfg = dataclasses.replace(self.cfg, data=dataclasses.replace(self.cfg.data, dataset=str(self.corpus)))
        ds = dataset_from_config(cfg)
        if any(ep.env_state is None for ep in ds.source.episodes):
            return None
        # every frame up to a few thousand, so the student's forward passes stay a small part of the analysis
        stride = max(1, ds.source.num_frames // 2000)
        data = p.probe_data(ds, self.r.teacher_horizon, stride)
        train, held = split_episodes(data.episode, 0.2)  # the teachers' own held-out episodes
        baselines = sorted((c["train"]["seed"], d) for c, d in self.trained_runs() if not c["align"]["weight"])
        student = QwenGR00T.from_pretrained(resolve_checkpoint(str(baselines[0][1])))
        features = {"world-model teacher": p.teacher_features(load_world_model(self.teachers["thaw-wm"]), ds, data),
                    "control teacher": p.teacher_features(load_world_model(self.teachers["thaw-control"]), ds, data),
                    f"baseline student (seed {baselines[0][0]})": p.student_features(student, ds, data)}
        scores = p.probe_scores(features, data, train, held)
        dims = {name: int(f.shape[1]) for name, f in features.items()}
        return {"horizon": self.r.teacher_horizon, "heldout_frames": int(len(held)), "train_frames": int(len(train)),
                "stride": stride, "scores": scores, "feature_dims": dims}

    def _probe_summary(self) -> str | None:
        result = self.probe()
        if result is None:
            return ("The corpus records no object positions, so the probe of the teachers' features did not run "
                    "(regenerate the corpus: `thaw reproduce --fresh`).")
        atomic_write_json(self.out / "report" / "probe.json", result)
        def said(v: dict) -> str:
            return f"{v['rmse_mm']:.1f} mm" + (f" (R^2 {v['r2']:.2f})" if v["r2"] is not None else "")

        shown = "; ".join(f"{name} {said(v)}" for name, v in result["scores"].items())
        still = any(v["r2"] is None for v in result["scores"].values())
        return (f"A linear probe (ridge regression) of the moved object's world position {result['horizon']} steps "
                f"ahead, fitted on {result['train_frames']} corpus frames and scored on {result['heldout_frames']} "
                f"held-out ones (the teachers' held-out episodes): held-out RMSE from each set of frame features, "
                f"{shown}. Features beat copying the present position only by knowing where the object goes."
                + (" (R^2 is left out where the held-out object barely moved.)" if still else ""))

    def _lacks(self, info: dict[str, Any]) -> str:
        from harness.teachers.world_model import load_world_model

        frames = info["total_frames"]
        params = sum(t.numel() for t in load_world_model(self.teachers["thaw-wm"]).parameters())
        return (f"the teacher is a {params:,}-parameter frame predictor trained on {frames} frames of play in the "
                "same scenes, not a video world model pretrained on large-scale video; the student is a ~1M-parameter "
                "randomly initialised backbone, not a pretrained VLM; and both train for minutes on a CPU. A null "
                "result here says the mechanism does not show at this scale, not that it fails at the paper's.")

    def estimate(self, todo: list[str], log) -> dict[str, float]:
        """Seconds each of `todo`'s stages should take here, from unit costs measured on this machine now
        (reproduce.estimate); announced, and kept in estimate.json beside the stages' measured times."""
        from reproduce.estimate import calibrate, stage_seconds
        from sweeps.profiles import load_profile

        costs = calibrate(self.cfg, self.tasks[0])
        held = self.held_jobs() if "sweep" in todo else {}
        stages = stage_seconds(self.cfg, costs, self.tasks, self._suite(), load_profile("local").max_parallel,
                               arms=len(VARIANTS), workers=self.preset.workers, held=held)
        stages = {k: v for k, v in stages.items() if k in todo}
        atomic_write_json(self.out / "estimate.json", {"unit_costs": costs.as_json(), "stages": stages, "held": held})
        if held:
            log(f"this folder holds {held['train']} of {held['trainings']} trainings and {held['eval']} of "
                f"{held['evaluations']} evaluations finished: the sweep runs the rest")
        log(f"estimated on this machine: about {sum(stages.values()) / 60:.1f} min for {', '.join(todo)} (measured "
            f"here now: {costs.physics_step * 1e3:.1f} ms a simulator step + {costs.render * 1e3:.1f} ms to draw its "
            f"views, {costs.student_step * 1e3:.0f} ms a student training step, on {costs.cores} core(s); evaluation "
            "counted as if every episode ran to its step limit, so an upper bound there)")
        return stages

    def held_jobs(self) -> dict[str, int]:
        """The sweep's trainings and evaluations this folder already holds finished (a folder run again
        after a preset change): the sweep reuses them, so the estimate leaves them out. Empty before
        the teachers exist (the sweep's plan needs their size), which is every fresh folder."""
        from sweeps.launch import plan
        from sweeps.spec import parse_spec
        from sweeps.state import DoneMarkers

        if not self.sweeps.is_dir() or not (self.teachers["thaw-wm"] / "teacher.json").is_file():
            return {}
        _, _, _, graph = plan(parse_spec(self.spec()), "local", str(self.sweeps))
        done = DoneMarkers()
        count = {"train": 0, "eval": 0, "trainings": 0, "evaluations": 0}
        for node in graph.nodes.values():
            if node.stage in ("train", "eval"):
                count["trainings" if node.stage == "train" else "evaluations"] += 1
                count[node.stage] += done(node.done_file)
        return count if count["train"] or count["eval"] else {}

    # ---- bookkeeping ----------------------------------------------------------------------------
    def stage_inputs(self) -> dict[str, str]:
        """{stage: digest of what it is made from}, each later stage's over the earlier ones it reads.
        The data stages: their generation settings, and the teachers' their corpus and training
        settings (never the sizes of the students, which they do not read); the sweep: the whole
        preset (what it trains and evaluates), over the demos and teachers it reads."""
        from harness.config import config_to_dict
        from harness.data.generate import GenerateSpec
        from sweeps.cells import digest

        def of(obj) -> str:
            return digest(json.loads(json.dumps(obj, default=str)), 16)

        r = self.r
        corpus = GenerateSpec.from_config(self.cfg, self._suite(), r.corpus_episodes_per_task, r.corpus_seed,
                                          kind="play", max_steps=r.corpus_max_steps).as_json()
        d = {"demos": of(GenerateSpec.from_config(self.cfg, self.tasks, None, None).as_json()), "corpus": of(corpus)}
        d["teachers"] = of({"corpus": corpus, "horizon": r.teacher_horizon, "steps": r.teacher_steps,
                            "seed": r.teacher_seed, "warp": r.teacher_warp, "views": list(self.cfg.model.views),
                            "image_size": self.cfg.model.image_size})
        d["sweep"] = of({"config": config_to_dict(self.cfg), "demos": d["demos"], "teachers": d["teachers"]})
        d["perturbed"] = of({"sweep": d["sweep"], "perturbation": r.perturbation})
        d["analysis"] = of({"sweep": d["sweep"], "perturbed": d["perturbed"]})
        return d

    def _changed(self, name: str, recorded: dict[str, Any], inputs: str) -> str | None:
        """Why finished stage `name` must run again (None: it stands). A stage finished before its
        inputs were recorded runs again too: each stage finds its own finished work (the data
        stages check their folders' settings, the sweep its jobs), so only the changed part runs."""
        if recorded.get("inputs") == inputs:
            return None
        if name == "teachers" and recorded.get("inputs"):
            raise ThawError(f"{self.out}: its teachers were trained with other settings than this preset's "
                            "(reproduce.teacher_* or the corpus); run `thaw reproduce --fresh` or choose another --out")
        return "its inputs changed since it ran" if recorded.get("inputs") else "it ran before its inputs were recorded"

    def state(self) -> dict[str, dict[str, Any]]:
        if not self.state_file.is_file():
            return {}
        state = read_json_file(self.state_file, "reproduce stage record")
        damaged = (f"reproduce stage record '{self.state_file}' {{}}; it is damaged: delete it and re-run (finished "
                   "data, teachers and jobs are found and kept), or use --fresh")
        if not isinstance(state, dict) or not all(isinstance(v, dict) for v in state.values()):
            raise ThawError(damaged.format("is not a map of stages"))
        for name, entry in state.items():
            seconds = entry.get("seconds")
            if not isinstance(entry.get("done"), bool):
                raise ThawError(damaged.format(f"gives stage '{name}' no done: true/false"))
            if isinstance(seconds, bool) or not isinstance(seconds, (int, float)) or not seconds >= 0:
                raise ThawError(damaged.format(f"gives stage '{name}' seconds {seconds!r}, not a number >= 0"))
        return state

    def _record(self, name: str, seconds: float, done: bool, inputs: str) -> None:
        """Set stage `name`'s time in stages.json: what it took in all, this run's part included."""
        state = self.state()
        state[name] = {"done": done, "seconds": seconds, "inputs": inputs}
        atomic_write_json(self.state_file, state)

    def _timed(self, name: str, fn, inputs: str) -> float:
        """Run stage `name`, keeping its time on record: every `heartbeat_s` while it runs (a SIGKILL
        loses at most that much), and as not done if it fails or is stopped, so the run that resumes
        it adds to what it had run. -> this run's seconds."""
        import threading

        before = self.state().get(name, {}).get("seconds", 0.0)
        t0 = time.perf_counter()
        stop, lock = threading.Event(), threading.Lock()

        def beat() -> None:
            while not stop.wait(self.heartbeat_s):
                with lock:
                    try:
                        if not stop.is_set():
                            self._record(name, before + time.perf_counter() - t0, False, inputs)
                    except (OSError, ThawError):
                        pass  # a beat is a bound on what a SIGKILL loses; the stage's own end reports a bad disk

        beating = threading.Thread(target=beat, name=f"reproduce-{name}-time", daemon=True)
        beating.start()
        done = False
        try:
            fn()
            done = True
        finally:  # a failure, Ctrl-C or a kill's SIGTERM too: the time spent stays on record
            with lock:
                stop.set()
                seconds = time.perf_counter() - t0
                self._record(name, before + seconds, done, inputs)
            beating.join()
        return seconds

    def publish(self, folder: Path) -> None:
        """Copy the report (Markdown, HTML, PNG figures, stage times, tables) to e.g. docs/."""
        from harness.io import atomic_dir

        src = self.out / "report"
        figures = [src / "figures" / f"{n}.png" for n in ("training_curves", "seed_device_spread")]
        files = [*src.glob("report.*"), src / "stage_times.json", *(f for f in figures if f.is_file()),
                 *(f for f in (src / "probe.json", src / RUNS_CSV) if f.is_file()), *(src / "tables").glob("*.md")]
        with atomic_dir(folder) as tmp:
            for f in files:
                dest = tmp / f.relative_to(src)
                dest.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(f, dest)

    def run(self, fresh: bool = False, progress: bool = True, log=print, publish: str | Path | None = None
            ) -> dict[str, Any]:
        from harness.locks import claim

        # one reproduction per folder: two would launch one sweep twice and race on stages.json
        self.out.parent.mkdir(parents=True, exist_ok=True)
        with claim(self.out, "reproduction folder"), _terminate_as_exit():
            return self._run(fresh, progress, log, publish)

    def _run(self, fresh: bool, progress: bool, log, publish: str | Path | None) -> dict[str, Any]:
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
        log(f"thaw reproduce --preset {self.name} -> {self.out} ({'; '.join(filter(None, (self.preset.description, self._seeds_note())))})")
        if kernels_note := self.limit_kernels():
            log(kernels_note)
        made = self.stage_inputs()
        before = self.state()
        # what runs: the unfinished stages and the finished ones whose inputs changed (a changed
        # teachers' stage is refused here, before anything runs)
        rerun = {name: self._changed(name, before[name], made[name]) for name, _ in stages
                 if before.get(name, {}).get("done")}
        todo = [name for name, _ in stages if not before.get(name, {}).get("done") or rerun.get(name)]
        estimate = self.estimate(todo, log) if todo else {}
        bar = tqdm(total=len(stages), desc="reproduce", unit="stage", disable=not progress, dynamic_ncols=True)
        took, expected = 0.0, 0.0  # this invocation's stages: measured, and as estimated
        for i, (name, fn) in enumerate(stages, 1):
            state = self.state()
            inputs, recorded = made[name], state.get(name, {})
            if recorded.get("done"):
                why = rerun.get(name)
                if why is None:
                    log(f"[{i}/{len(stages)}] {name}: already done ({recorded['seconds']:.1f} s earlier)")
                    bar.update(1)
                    continue
                log(f"[{i}/{len(stages)}] {name}: done before, but {why}: running it again (what it finds "
                    f"finished is kept)")
            elif recorded.get("seconds"):
                log(f"[{i}/{len(stages)}] {name}: resuming ({recorded['seconds']:.1f} s spent on it before it "
                    "was stopped; what it finished is kept)")
            # a stage run again adds its time to what it took before: the folder's work in all
            seconds = self._timed(name, fn, inputs)
            if name not in rerun:  # a stage run again may find its work done: its time says nothing of the rate
                took, expected = took + seconds, expected + estimate.get(name, 0.0)
            left = sum(estimate.get(n, 0.0) for n, _ in stages[i:] if n in todo)
            # the rest, rescaled by how the stages run from scratch so far compared with their estimates
            scale = took / expected if expected > 0 else 1.0
            rest = f"; about {left * scale / 60:.1f} min left" if left else ""
            log(f"[{i}/{len(stages)}] {name}: done in {seconds:.1f} s{rest}")
            bar.update(1)
        bar.close()
        if publish is not None:
            self.publish(Path(publish))
        total = sum(v["seconds"] for v in self.state().values())
        log(f"report: {self.out / 'report' / 'report.md'} (and report.html); stages took {total:.1f} s in all")
        return {"out": str(self.out), "report": str(self.out / "report" / "report.md"), "stages": self.state()}


@contextlib.contextmanager
def _terminate_as_exit():
    """SIGTERM (`kill`, a scheduler's preemption) ends the run as Ctrl-C does: as an exception, so the
    running stage's time is recorded and the folder's claim released, instead of the process dying
    mid-stage with neither. Only where this thread may set handlers (the main thread)."""
    import signal
    import sys
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def stop(signum, frame):
        print("thaw reproduce: terminated (SIGTERM); run it again to resume", file=sys.stderr)
        raise SystemExit(128 + signum)

    before = signal.signal(signal.SIGTERM, stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, before)


def environment_summary(evals) -> str:
    """Where the figures came from: the evaluations' own fingerprints (harness.eval.fingerprint) and the
    packages installed here. Training and evaluation are bit-for-bit repeatable in one environment,
    not across CPUs whose kernels round differently or across package versions."""
    from importlib import metadata

    def seen(col: str) -> str:
        values = sorted({str(v) for v in evals[col].dropna()}) if col in evals else []
        return " / ".join(values) or "unrecorded"

    versions = []
    for pkg in ("torch", "transformers", "mujoco", "robosuite", "numpy"):
        try:
            versions.append(f"{pkg} {metadata.version(pkg)}")
        except metadata.PackageNotFoundError:
            versions.append(f"{pkg} not installed")
    # the caps on MKL's and oneDNN's kernels, which torch's own capability does not show (absent: none set,
    # or records from before they were kept)
    limits = seen("device.cpu_limits")
    limits = "" if limits == "unrecorded" else f"; capped by {limits}"
    return (f"Environment: evaluated on {seen('device.cpu')} (torch's CPU kernels: {seen('device.cpu_capability')}"
            f"{limits}; renderer {seen('device.renderer')}), with {', '.join(versions)}, Python {platform.python_version()}. "
            "The figures repeat bit for bit in the same environment; another CPU or other package versions "
            "can move them (floating-point kernels that round differently).")
