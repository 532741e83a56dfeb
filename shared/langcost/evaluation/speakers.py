"""Who turns a said instruction into costs: the learned model, or ground truth.

``--model oracle`` replaces the model with ground truth: a goal directive's C and M are the training
targets of the A* path from the robot to the instruction's true goal (in the Franka world, on the arm's
map). It measures the corrector and Algorithm 1 alone.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from langcost.config import FrankaConfig, WorldConfig
from langcost.data.targets import (
    constant_map,
    path_targets,
    stay_away_cost,
    velocity_code,
)
from langcost.evaluation.asking import AskBack, converse, meant
from langcost.instructions import Kind
from langcost.language.grounding import ground
from langcost.language.templates import Instruction
from langcost.model.checkpoint import MODEL_NAMES
from langcost.model.inference import CostPredictor, Prediction
from langcost.perception.scene_camera import SceneCamera
from langcost.planner.correction import LanguageCost
from langcost.rollout.corrector import CorrectorConfig
from langcost.rollout.routes import Grid, route
from langcost.world.render import PixelMap, render_frame
from langcost.world.scene import CONSTRAINT_TYPES, Scene
from langcost.worlds import arm_fit

if TYPE_CHECKING:
    from langcost.franka.fit import ArmFit

ORACLE = "oracle"


@dataclass
class Spoken:
    """A correction's language cost with what it came from (for figures); ``cost`` is None when it was refused."""

    cost: LanguageCost | None
    kind: str  # a Kind, or "refused"
    image: np.ndarray  # the render the model saw
    position: np.ndarray  # C at the model's resolution
    mask: np.ndarray  # M


# (instruction, its true goal or None, scene, robot xy, correction id) -> Spoken
Speaker = Callable[..., Spoken]


class ModelSpeaker:
    """The learned model: text, the current render and the robot position -> C, M (it never sees the true goal).

    The render is the 2-D world's or the Franka world's overhead camera (``use_world``), the same camera the
    episodes run under, so the model sees what perception would hand it. A speaker made without a checkpoint
    or with a shipped model's name (``shipped``: ``default``, ``small``) also switches to that model's file for each
    world's camera, as the stack's inference does.
    """

    def __init__(self, predictor: CostPredictor, world: WorldConfig, shipped: str | None = None) -> None:
        self.predictor = predictor
        self.world = world
        self.camera = SceneCamera("2d", world)
        self.shipped = shipped
        self._by_world: dict[str, CostPredictor] = {"2d": predictor}
        self.ask_back: AskBack | None = None  # set: an unsure reading is asked back and the user answers

    def predictor_for(self, kind: str) -> CostPredictor:
        """The model this speaker uses in world ``kind``: its own checkpoint, or the one shipped for that camera."""
        if not self.shipped:
            return self.predictor
        if kind not in self._by_world:
            self._by_world[kind] = CostPredictor(self.shipped, precision=self.predictor.precision, world=kind)
        return self._by_world[kind]

    def use_world(self, kind: str, franka: FrankaConfig | None = None) -> None:
        self.camera.close()
        self.camera = SceneCamera(kind, self.world, franka)
        self.predictor = self.predictor_for(kind)

    def render(self, scene: Scene) -> np.ndarray:
        return self.camera.rgb(scene)

    def __call__(
        self, ins: Instruction, goal: tuple[float, float] | None, scene: Scene, robot: tuple[float, float], cid: str
    ) -> Spoken:
        image = self.render(scene)
        intent = self.predictor.read(ins.text)
        if self.ask_back is not None:
            ex = converse(
                ins.text,
                intent,
                meant(ins.type, ins.object),
                self.predictor.read,
                self.ask_back.rephraser(ins.type, ins.object, ins.text),
            )
            self.ask_back.exchanges.append(ex)
            ins, intent = dataclasses.replace(ins, text=ex.text), ex.intent
        if intent is not None and ground(intent, self.camera.objects(scene)) is not None:  # refused, as inference would
            blank = np.zeros((self.predictor.px, self.predictor.px), np.float32)
            return Spoken(None, "refused", image, blank, blank)
        seen = [self.camera.seen(scene)]
        p = self.predictor.predict(ins.text, image[None], np.array([robot]), self.world.size_m, intent, seen)[0]
        if self.predictor.cfg.ablation == "no-mask":  # no mask to read the kind from: use the instruction's
            p = dataclasses.replace(p, kind=Kind.CONSTRAINT if ins.type in CONSTRAINT_TYPES else Kind.GOAL)
        return Spoken(p.language_cost(cid, ins.text, self.world.image_px), p.kind, image, p.position, p.mask)


class OracleSpeaker:
    """Ground-truth maps: the training target of the A* path to the instruction's true goal (an upper bound)."""

    def __init__(self, world: WorldConfig, px: int = 64, cfg: CorrectorConfig | None = None) -> None:
        self.world = world
        self.px = px
        self.cfg = cfg or CorrectorConfig()
        self._grids: dict[int, Grid] = {}
        self._arm: ArmFit | None = None

    def use_world(self, kind: str, franka: FrankaConfig | None = None) -> None:
        """Ground truth routes where the robot can be: round the footprints in 2-D, on the arm's map of the
        simulator's own bodies in the Franka world (:class:`~langcost.franka.fit.ArmFit`). It never reads
        perception's output."""
        self._arm = arm_fit(kind, franka, self.world)
        self._grids.clear()

    def _grid(self, scene: Scene) -> Grid:
        if id(scene) not in self._grids:
            self._grids[id(scene)] = (
                Grid.from_blocked(self._arm.blocked(scene), self.world.size_m)
                if self._arm is not None
                else Grid.of(scene, self.cfg.grid_px)
            )
        return self._grids[id(scene)]

    def __call__(
        self, ins: Instruction, goal: tuple[float, float] | None, scene: Scene, robot: tuple[float, float], cid: str
    ) -> Spoken:
        pm = PixelMap(self.world.size_m, self.px)
        ones = constant_map(1.0, self.px)
        if ins.type in CONSTRAINT_TYPES:
            vel = velocity_code(ins.type)
            c = (
                stay_away_cost((scene.object(ins.object).x, scene.object(ins.object).y), pm)
                if ins.object
                else constant_map(0.0, self.px)
            )
            p = Prediction(position=c, velocity=constant_map(vel, self.px), mask=ones, kind=Kind.CONSTRAINT)
        else:
            if goal is None:
                raise ValueError("the oracle needs the instruction's true goal")
            c, m = path_targets(route(self._grid(scene), robot, goal, self.cfg), pm)
            p = Prediction(position=c, velocity=ones, mask=m, kind=Kind.GOAL)
        image = render_frame(scene, px=self.world.image_px).rgb
        return Spoken(p.language_cost(cid, ins.text, self.world.image_px), p.kind, image, p.position, p.mask)


def make_speaker(model: str | None, world: WorldConfig, precision: str = "auto") -> ModelSpeaker | OracleSpeaker:
    """``oracle`` -> ground-truth maps; anything else -> the checkpoint at that path (None: the shipped ones, each
    world's own)."""
    if model == ORACLE:
        return OracleSpeaker(world)
    shipped = (model or "default") if (not model or model in MODEL_NAMES) else None
    return ModelSpeaker(CostPredictor(model, precision=precision), world, shipped=shipped)
