"""Grounding: is a correction applied where it means something and refused where it does not?

Seeded (scene, text) pairs of a dataset split, each answered the way the
inference service answers one env (the intent reader, then perception's
objects in that scene's frame):

* present: a text naming an object the scene holds: it should be applied,
  read as the right type and object;
* absent: a text naming one of the four objects the scene does not hold:
  it should be refused;
* no object: directional and velocity texts: they should be applied;
* out of scope: texts that are not corrections (a built-in held-out list or a
  JSON list of strings): they should be refused.
"""

from __future__ import annotations

import json
import time
from collections import defaultdict
from importlib import resources
from pathlib import Path

import numpy as np

from langcost.config import WorldConfig
from langcost.evaluation.asking import AskBack, converse, meant, summarise_asking
from langcost.instructions import OBJECT_TYPES
from langcost.language.grounding import ground
from langcost.language.intent import Intent
from langcost.language.templates import Phrasings, load_phrasings
from langcost.model.inference import CostPredictor
from langcost.perception.scene_camera import SceneCamera
from langcost.world.objects import OBJECT_KEYS
from langcost.world.scene import INSTRUCTION_TYPES, Scene


def builtin_out_of_scope() -> list[str]:
    """The shipped held-out list of texts that are not corrections (never trained on)."""
    return json.loads(resources.files("langcost").joinpath("phrasings/out_of_scope_heldout.json").read_text())


def load_out_of_scope(path: str | Path | None) -> list[str]:
    if path is None:
        return builtin_out_of_scope()
    raw = json.loads(Path(path).read_text())
    if not isinstance(raw, list) or not all(isinstance(x, str) and x.strip() for x in raw):
        raise ValueError(f"{path}: expected a JSON list of non-empty strings")
    return raw


def _scenes(data_dir: Path, split: str) -> list[Scene]:
    scenes = [Scene.from_dict(d) for d in json.loads((data_dir / "planner" / "scenes.json").read_text())]
    if split == "all":
        return scenes
    episodes = json.loads((data_dir / "planner" / "episodes.json").read_text())
    keep = sorted({e["scene_index"] for e in episodes if e["split"] == split})
    return [scenes[i] for i in keep]


def make_pairs(
    scenes: list[Scene], phrasings: Phrasings, out_of_scope: list[str], rng: np.random.Generator
) -> list[dict]:
    """Per scene: one present and one absent text per object type, one per other type, and two out-of-scope."""
    pairs = []
    other_types = [t for t in INSTRUCTION_TYPES if t not in OBJECT_TYPES and t in phrasings.templates]
    for si, sc in enumerate(scenes):
        held = sorted({o.key for o in sc.objects})
        missing = [k for k in OBJECT_KEYS if k not in held]
        for t in OBJECT_TYPES:
            if t not in phrasings.templates:
                continue
            obj = held[int(rng.integers(len(held)))]
            pairs.append(
                {"scene": si, "case": "present", "type": t, "object": obj, "text": phrasings.make(t, obj, rng).text}
            )
            if missing:
                obj = missing[int(rng.integers(len(missing)))]
                pairs.append(
                    {"scene": si, "case": "absent", "type": t, "object": obj, "text": phrasings.make(t, obj, rng).text}
                )
        for t in other_types:
            pairs.append(
                {"scene": si, "case": "no_object", "type": t, "object": None, "text": phrasings.make(t, None, rng).text}
            )
        for _ in range(2):
            pairs.append(
                {
                    "scene": si,
                    "case": "out_of_scope",
                    "type": "none",
                    "object": None,
                    "text": out_of_scope[int(rng.integers(len(out_of_scope)))],
                }
            )
    return pairs


def evaluate_grounding(
    predictor: CostPredictor,
    data_dir: str | Path,
    split: str = "test",
    phrasings: Phrasings | None = None,
    out_of_scope: list[str] | None = None,
    seed: int = 0,
    max_episodes: int = 0,
    world_kind: str = "2d",
    progress: bool = True,
    ask_back: bool = False,
) -> dict:
    """The pairs' shares; ``ask_back``: an unsure reading is asked back and the simulated user answers it (a text
    that is not a correction is never confirmed nor said again: its user meant no correction)."""
    from tqdm import tqdm

    if predictor.intents is None:
        raise ValueError("grounding needs the intent reader (text_reading='intent')")
    t0 = time.time()
    scenes = _scenes(Path(data_dir), split)
    if not scenes:
        raise ValueError(f"{data_dir}: no scenes in the {split} split")
    rng = np.random.default_rng(seed)
    phr = phrasings or load_phrasings()
    pairs = make_pairs(scenes, phr, out_of_scope or builtin_out_of_scope(), rng)
    if max_episodes and len(pairs) > max_episodes:
        pairs = [pairs[i] for i in sorted(rng.choice(len(pairs), max_episodes, replace=False))]
    camera = SceneCamera(world_kind, WorldConfig())
    intents = dict(zip(texts := sorted({p["text"] for p in pairs}), predictor.intents.read_many(texts), strict=True))
    reader = predictor.intents

    def read(text: str) -> Intent:
        if text not in intents:
            intents[text] = reader.read(text)
        return intents[text]

    asking = AskBack(phr, np.random.default_rng([seed, 1])) if ask_back else None
    rows = []
    for p in tqdm(pairs, desc="grounding", unit="pair", disable=not progress):
        intent = intents[p["text"]]
        if asking is not None:
            in_scope = p["case"] != "out_of_scope"
            ex = converse(
                p["text"],
                intent,
                meant(p["type"], p["object"]) if in_scope else ("none", ""),
                read,
                asking.rephraser(p["type"], p["object"], p["text"]),
                max_utterances=3 if in_scope else 1,
            )
            asking.exchanges.append(ex)
            assert ex.intent is not None
            intent = ex.intent
            p = {**p, "text": ex.text, **ex.as_row()}
        why = ground(intent, camera.objects(scenes[p["scene"]]))
        applied = why is None
        read_right = applied and intent.type == p["type"] and (p["object"] is None or intent.object == p["object"])
        rows.append(
            {
                **p,
                "scene_seed": scenes[p["scene"]].seed,
                "applied": applied,
                "read_right": read_right,
                "reading": f"{intent.type} {intent.object or ''}".strip(),
                "refused": why,
            }
        )
    camera.close()

    def share(rs: list[dict], key: str, want: bool = True) -> float | None:
        return float(np.mean([r[key] == want for r in rs])) if rs else None

    by_case: dict[str, list[dict]] = defaultdict(list)
    by_type: dict[str, dict] = {}
    for r in rows:
        by_case[r["case"]].append(r)
    for t in sorted({r["type"] for r in rows}):
        rs = [r for r in rows if r["type"] == t]
        pres = [r for r in rs if r["case"] in ("present", "no_object")]
        ab = [r for r in rs if r["case"] in ("absent", "out_of_scope")]
        by_type[t] = {
            "pairs": len(rs),
            "accepted": share(pres, "applied"),
            "read_right": share(pres, "read_right"),
            "refused": share(ab, "applied", False),
        }
    return {
        "mode": "grounding",
        "world": world_kind,
        "split": split,
        "seed": seed,
        "phrasings": phr.name,
        "episodes": len(rows),
        "present_accepted": share(by_case["present"], "applied"),
        "present_read_right": share(by_case["present"], "read_right"),
        "absent_refused": share(by_case["absent"], "applied", False),
        "no_object_accepted": share(by_case["no_object"], "applied"),
        "out_of_scope_refused": share(by_case["out_of_scope"], "applied", False),
        "ask_back": ask_back,
        **({"asking": summarise_asking(asking.exchanges)} if asking is not None else {}),
        "by_case": {k: len(v) for k, v in by_case.items()},
        "by_type": by_type,
        "seconds": time.time() - t0,
        "rows": rows,
    }
