"""``langcost report``: run the evaluation suite and write REPORT.md beside the paper's numbers.

Sections: the planner evaluation (from the dataset directory), goal-as-
language on the split (Table III and Table I's last row), Table I with the
simulated corrector (Hard, and Solvable + Hard), composition in time (Fig. 7),
generalisation (Table IV, 2-D), and the Franka world (goal-as-language on its
camera, Table I on the hard set, Table IV with pybullet clutter and unseen
poses). Each section records the command and
seed that reproduce it and the time it took; every result is also written as
JSON beside the report. Figures (PNG): image / C / M / C*M / trajectory
panels of corrected episodes, success as a function of the success radius,
and success by path length.

``--quick`` runs a few dozen episodes per section; without ``--data`` it
first makes a tiny dataset with datagen (for CI).
"""

from __future__ import annotations

import argparse
import json
import shlex
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from langcost.config import WorldConfig
from langcost.evaluation import correction_runs as runs
from langcost.evaluation import report_sections, speakers, table1
from langcost.evaluation.correction_runs import RunSettings
from langcost.evaluation.report_render import (
    PAPER_TABLE1,
    Section,
    bar_plot,
    command_line,
    episode_panels,
    line_plot,
    md_table,
    pct,
    success_curve,
)
from langcost.instructions import CONSTRAINT_TYPES, report_groups
from langcost.language.templates import load_phrasings
from langcost.rollout.planner_sweep import SPLITS

SHIPPED_LABEL = "shipped (langcost/weights/default.pt; the Franka section franka.pt)"

PAPER_TABLE3 = {  # all, short, medium, long
    "Above": (0.77, 0.86, 0.83, 0.40),
    "Below": (0.66, 0.70, 0.77, 0.46),
    "Left of": (0.45, 0.82, 0.33, 0.12),
    "Right of": (0.49, 0.92, 0.47, 0.17),
    "Behind": (0.20, 0.17, 0.26, 0.18),
    "In front of": (0.76, 0.83, 0.50, None),
    "Positional": (1.00, 1.00, None, None),
    "Velocity": (1.00, None, None, None),
    "Stay Away": (0.95, None, None, None),
}
TABLE3_TYPES = report_groups()


@dataclass(frozen=True)
class ReportConfig:
    """How big each section is; ``quick`` is a few dozen episodes each."""

    out: Path
    data: Path | None
    model: str | None
    seed: int = 0
    split: str = "test"
    quick: bool = False
    threads: int = 2
    gal_episodes: int = 0  # per goal-as-language suite (0: all)
    hard_episodes: int = 0  # Table I, hard suite
    all_episodes: int = 0  # Table I, solvable + hard suite
    composition_episodes: int = 0
    grounding_pairs: int = 0
    generalisation_episodes: int = 0
    franka_episodes: int = 0  # per Franka run (0: the hard set / the split)
    panels: int = 4

    @classmethod
    def from_args(cls, a: argparse.Namespace) -> ReportConfig:
        sizes = (
            dict(
                gal_episodes=12,
                hard_episodes=12,
                all_episodes=16,
                composition_episodes=8,
                grounding_pairs=24,
                generalisation_episodes=8,
                franka_episodes=2,
            )
            if a.quick
            else dict(all_episodes=0, composition_episodes=100)
        )
        if getattr(a, "max_episodes", 0):
            n = a.max_episodes
            sizes = {
                k: (min(v, n) if v else n)
                for k, v in {
                    **dict(
                        gal_episodes=0,
                        hard_episodes=0,
                        all_episodes=0,
                        composition_episodes=0,
                        grounding_pairs=0,
                        generalisation_episodes=0,
                        franka_episodes=0,
                    ),
                    **sizes,
                }.items()
            }
        return cls(
            out=Path(a.out),
            data=Path(a.data) if a.data else None,
            model=a.model,
            seed=a.seed,
            split=a.split,
            quick=a.quick,
            threads=a.threads,
            **sizes,
        )


# ---- the report ------------------------------------------------------------------------------
class Report:
    def __init__(self, cfg: ReportConfig) -> None:
        self.cfg = cfg
        self.world = WorldConfig()
        self.sections: list[Section] = []
        self.figures: list[tuple[str, str]] = []
        self.json: dict[str, dict] = {}
        self.kept: list[runs.CorrectedEpisode] = []
        self.curves: dict[str, list[float]] = {}
        self.gal_heldout: dict | None = None  # goal-as-language with held-out phrasings, for Table IV's row

    @property
    def data(self) -> Path:
        assert self.cfg.data is not None
        return self.cfg.data

    def model_flag(self) -> list[str]:
        return ["--model", self.cfg.model] if self.cfg.model else []

    def eval_flags(self, episodes: int) -> list[object]:
        """The ``langcost eval`` flags that reproduce a section: split, data, seed, model, episode cap."""
        flags: list[object] = ["--split", self.cfg.split, "--data", self.data, "--seed", self.cfg.seed]
        return flags + self.model_flag() + (["--max-episodes", episodes] if episodes else [])

    def save_json(self, name: str, res: dict) -> str:
        path = self.cfg.out / f"{name}.json"
        path.write_text(json.dumps(res, indent=1) + "\n")
        self.json[name] = res
        return path.name

    def figure(self, name: str, img: np.ndarray | None, caption: str) -> None:
        from langcost.drawing import save_png

        if img is None:
            return
        save_png(img, self.cfg.out / name)
        self.figures.append((name, caption))

    # -- sections -------------------------------------------------------------------------
    def planner(self) -> Section:
        t0 = time.time()
        top = json.loads((self.data / "summary.json").read_text()) if (self.data / "summary.json").exists() else {}
        summ = top.get("planner")
        if summ is None:
            rows = json.loads((self.data / "planner" / "episodes.json").read_text())
            summ = {"episodes": len(rows), "success_rate": float(np.mean([r["success"] for r in rows])), "seed": None}
        by_split = summ.get("by_split", {})
        body = md_table(
            ["", "ours", "paper"],
            [
                ["episodes", str(summ["episodes"]), "–"],
                ["planner success (all)", pct(summ["success_rate"]), "93.6% (6.4% failed)"],
                ["hard episodes", str(summ.get("hard_episodes", "–")), "–"],
                ["stalled next to an object", str(summ.get("hard_stalled_by_object", "–")), "–"],
            ]
            + [
                [f"{sp}: solvable / hard", f"{by_split[sp]['solvable']} / {by_split[sp]['hard']}", "–"]
                for sp in SPLITS
                if sp in by_split
            ],
        )
        self.save_json("planner", summ)
        return Section(
            "Planner evaluation (the hard set)",
            body,
            [
                command_line(
                    "datagen",
                    "--envs",
                    top.get("envs", "N"),
                    "--starts",
                    top.get("starts", "S"),
                    "--seed",
                    top.get("seed", "SEED"),
                    "--px",
                    top.get("px", 64),
                    "--out",
                    self.data,
                )
            ],
            time.time() - t0,
        )

    def goal_as_language(self, predictor: object) -> Section:
        from langcost.evaluation.language_eval import evaluate_goal_as_language

        t0 = time.time()
        n = self.cfg.gal_episodes
        args = dict(split=self.cfg.split, seed=self.cfg.seed, max_episodes=n)
        solv = evaluate_goal_as_language(predictor, self.data, suite="solvable", **args)  # type: ignore[arg-type]
        hard = evaluate_goal_as_language(predictor, self.data, suite="hard", **args)  # type: ignore[arg-type]
        held = evaluate_goal_as_language(
            predictor,  # type: ignore[arg-type]
            self.data,
            suite="solvable",
            phrasings=load_phrasings("heldout"),
            **args,
        )
        self.save_json("goal-as-language-solvable", solv)
        self.save_json("goal-as-language-hard", hard)
        self.save_json("goal-as-language-heldout", held)
        self.gal_heldout = held
        self.gal_row = table1.goal_as_language_row(hard, solv, self.data, self.cfg.split)
        rows = solv["rows"]
        table = []
        for label, types in TABLE3_TYPES.items():
            rs = [r for r in rows if r["type"] in types]
            cells = [runs.rate([r["success"] for r in rs])]
            for length in ("short", "medium", "long"):
                cells.append(runs.rate([r["success"] for r in rs if r["length"] == length]))
            paper = PAPER_TABLE3[label]
            hs = [r["success"] for r in held["rows"] if r["type"] in types]
            table.append(
                [label, str(len(rs))]
                + [f"{pct(o)} ({pct(p)})" for o, p in zip(cells, paper, strict=True)]
                + [f"{pct(runs.rate(hs))} of {len(hs)}"]
            )
        body = (
            f"Solvable set, {solv['episodes']} episodes, overall {pct(solv['success_rate'])} (paper 69%); the paper's "
            "number in brackets. The last column is the same seeded episodes with the corrections said in the held-out "
            "phrasings (`phrasings/heldout.json`: templates and object names never used in training), overall "
            f"{pct(held['success_rate'])} of {held['episodes']}.\n\n"
            + md_table(["type", "episodes", "all", "short", "medium", "long", "held-out phrasings"], table)
        )
        self.curves["goal-as-language (solvable)"] = [
            r["final_distance"] for r in rows if r["type"] not in CONSTRAINT_TYPES
        ]
        lengths = ["short", "medium", "long"]
        self.figure(
            "success_by_length.png",
            bar_plot(
                lengths,
                {
                    "ours": [runs.rate([r["success"] for r in rows if r["length"] == L]) for L in lengths],
                },
                "goal-as-language success by path length (solvable)",
            ),
            "Goal-as-language success by path length (short < 40 steps, medium 40-60, long > 60).",
        )
        flags = self.eval_flags(n)
        return Section(
            "Goal-as-language by instruction type (Table III)",
            body,
            [command_line("eval", "--mode", "goal-as-language", "--suite", s, *flags) for s in ("solvable", "hard")]
            + [
                command_line(
                    "eval", "--mode", "goal-as-language", "--suite", "solvable", "--phrasings", "heldout", *flags
                )
            ],
            time.time() - t0,
        )

    def table1(self, speaker: object) -> Section:
        t0 = time.time()
        runs = {}
        cmds = []
        for suite, n in (("hard", self.cfg.hard_episodes), ("all", self.cfg.all_episodes)):
            keep: list[runs.CorrectedEpisode] = []
            res = table1.evaluate_corrections(
                speaker,  # type: ignore[arg-type]
                self.data,
                2,
                self.cfg.split,
                suite,
                run=RunSettings(seed=self.cfg.seed, max_episodes=n),
                keep=keep,
            )
            runs[suite] = res
            self.kept += keep
            self.curves[f"two corrections ({suite})"] = res["final_distances"]
            self.save_json(f"table1-{suite}", res)
            flags = [
                "--suite",
                suite,
                "--split",
                self.cfg.split,
                "--data",
                self.data,
                "--seed",
                self.cfg.seed,
                *self.model_flag(),
            ]
            if n:
                flags += ["--max-episodes", n]
            cmds.append(command_line("eval", "--mode", "two-corrections", *flags, "--json", f"table1-{suite}.json"))
        hard, every = runs["hard"]["table1"], runs["all"]["table1"]
        gal = getattr(self, "gal_row", {"hard": None, "solvable_plus_hard": None})
        rows = []
        for key, label in (
            ("planner", "Planner"),
            ("planner_rerun", "Planner, run again (no correction)"),
            ("single_correction", "Single-correction"),
            ("two_corrections", "Two-corrections"),
        ):
            paper = PAPER_TABLE1.get(key, (None, None))
            rows.append(
                [
                    label,
                    pct(hard.get(key, {}).get("hard")),
                    pct(hard.get(key, {}).get("solvable_plus_hard")),
                    pct(every.get(key, {}).get("solvable_plus_hard")),
                    pct(paper[0]),
                    pct(paper[1]),
                ]
            )
        rows.append(
            [
                "Goal-as-Language",
                pct(gal["hard"]),
                pct(gal["solvable_plus_hard"]),
                "–",
                pct(PAPER_TABLE1["goal_as_language"][0]),
                pct(PAPER_TABLE1["goal_as_language"][1]),
            ]
        )
        rh = runs["hard"]
        body = (
            f"Hard: {rh['episodes']} of the split's {rh['split_counts']['hard']} hard episodes; "
            f"Solvable + Hard (measured): {runs['all']['episodes']} of its {runs['all']['split_counts']['episodes']} "
            f"episodes. Budget: {rh['budget']['base_steps']} steps, after a correction at step t at least t + "
            f"{rh['budget']['extra_steps_per_correction']}. The single-correction row comes from the "
            "two-corrections run (success before the second correction). 'Solvable + Hard (from Hard)' counts the "
            "solvable episodes as the recorded planner evaluation did. Model: "
            f"`{rh['model_path'] or rh['model']}`.\n\n"
            + md_table(
                [
                    "",
                    "Hard",
                    "Solvable + Hard (from Hard)",
                    "Solvable + Hard (measured)",
                    "paper Hard",
                    "paper Solvable + Hard",
                ],
                rows,
            )
            + f"\n\nHard episodes that succeeded with no correction said: {rh['uncorrected_successes']}; corrections "
            f"said per episode: {rh['corrections_said']}.\n"
        )
        return Section("Goal reaching with corrections (Table I)", body, cmds, time.time() - t0)

    # -- output ---------------------------------------------------------------------------------
    def write(self, argv: list[str], total: float) -> Path:
        radii = np.linspace(0, 0.05, 51)
        self.figure(
            "success_vs_radius.png",
            line_plot(
                {k: (radii * 100, success_curve(v, radii)) for k, v in self.curves.items() if v},
                "success vs success radius",
                "radius (cm)",
                "success",
                mark_x=self.world.success_radius_m * 100,
            ),
            "Success rate as a function of the success radius (from each episode's distance to its goal at the "
            f"end of its budget; grey: the paper's radius, {self.world.success_radius_m * 1000:.1f} mm).",
        )
        self.figure(
            "corrected_episodes.png",
            episode_panels(self.kept, self.cfg.panels, self.world),
            "Corrected episodes: the render with the robot (white) and the instruction's true goal (yellow), the "
            "predicted C, M and C*M of the first correction, and the whole trajectory (start grey, task goal green).",
        )
        lines = [
            "# langcost evaluation report",
            "",
            f"Command: `langcost report {' '.join(shlex.quote(a) for a in argv)}`  ",
            f"Data: `{self.data}`; model: `{self.cfg.model or SHIPPED_LABEL}`; "
            f"seed {self.cfg.seed}; "
            f"split {self.cfg.split}; {'quick (small subsets)' if self.cfg.quick else 'full'}; total {total:.0f} s.",
            "",
        ]
        for s in self.sections:
            lines += [f"## {s.title}", "", s.body, "", f"Took {s.seconds:.1f} s. Reproduce with:", ""]
            lines += [f"    {c}" for c in s.commands] + [""]
        if self.figures:
            lines += ["## Figures", ""]
            for name, cap in self.figures:
                lines += [f"![{name}]({name})", "", cap, ""]
        lines += [
            "Every section's full result is in the JSON files beside this report: "
            + ", ".join(f"`{k}.json`" for k in self.json)
            + "."
        ]
        path = self.cfg.out / "REPORT.md"
        path.write_text("\n".join(lines) + "\n")
        return path


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="langcost report", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--out", required=True, help="directory for REPORT.md, figures and JSON")
    p.add_argument(
        "--data", default=None, help="dataset directory (default: with --quick, a tiny one made with datagen)"
    )
    p.add_argument("--model", default=None, help="checkpoint (default: the shipped model; 'oracle': ground-truth maps)")
    p.add_argument("--quick", action="store_true", help="a few dozen episodes per section")
    p.add_argument(
        "--max-episodes", type=int, default=0, help="cap every section at this many episodes (seeded subsets)"
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--split", default="test", choices=["train", "val", "test", "all"])
    p.add_argument("--threads", type=int, default=2)
    p.add_argument(
        "--skip",
        nargs="*",
        default=[],
        choices=["goal-as-language", "grounding", "table1", "composition", "generalisation", "franka"],
        help="sections to leave out",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    import sys

    import torch
    from tqdm import tqdm

    argv = list(sys.argv[1:] if argv is None else argv)
    a = build_parser().parse_args(argv)
    torch.set_num_threads(a.threads)
    cfg = ReportConfig.from_args(a)
    cfg.out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    if cfg.data is None:
        if not cfg.quick:
            print("langcost report: --data is required without --quick", file=sys.stderr)
            return 2
        from langcost.data.datagen import generate_dataset

        data = cfg.out / "data"
        generate_dataset(data, envs=4, starts=4, seed=cfg.seed, px=32, min_hard=2)
        cfg = ReportConfig(**{**cfg.__dict__, "data": data, "split": "all"})
    rep = Report(cfg)
    speaker = speakers.make_speaker(cfg.model, rep.world)
    predictor = speaker.predictor if isinstance(speaker, speakers.ModelSpeaker) else None
    steps = [("planner", lambda: rep.planner())]
    if predictor is not None and "goal-as-language" not in a.skip:
        steps.append(("goal-as-language", lambda: rep.goal_as_language(predictor)))
    if predictor is not None and predictor.intents is not None and "grounding" not in a.skip:
        steps.append(("grounding", lambda: report_sections.grounding_section(rep, predictor)))
    if "table1" not in a.skip:
        steps.append(("table1", lambda: rep.table1(speaker)))
    if "composition" not in a.skip:
        steps.append(("composition", lambda: report_sections.composition_section(rep, speaker)))
    if "generalisation" not in a.skip:
        steps.append(("generalisation", lambda: report_sections.generalisation_section(rep, speaker)))
    if "franka" not in a.skip:
        steps.append(("franka", lambda: report_sections.franka_section(rep, speaker)))
    for name, fn in tqdm(steps, desc="report", unit="section"):
        tqdm.write(f"report: {name}")
        rep.sections.append(fn())
    path = rep.write(argv, time.time() - t0)
    print(f"wrote {path}")
    return 0
