"""Build a 2-D :class:`~langcost.world.scene.Scene` as a pybullet table top with the Panda.

pybullet_data has no YCB models, so each object is composed from primitives at
its real footprint and height: a body (box, rounded box or stadium for the
bottles) plus a thin label stripe and an accent disc on top, in the colours of
:mod:`langcost.world.objects`, laid out like the 2-D render so the top-down
camera sees the same thing the model was trained on.

Objects and clutter are solid and static (mass 0): every link of the arm,
fingers included, collides with them and with the table, and they never move,
so the scene stays exactly where the camera saw it. An object's collision shape
is made of the same primitives as what the camera sees (rounded corners and
stadium ends included, label and cap on top). The world refuses a step that
would bring the arm into contact with one (``FrankaWorld``), as the 2-D world
refuses a step into a footprint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as p
import pybullet_data

from langcost.config import FrankaConfig
from langcost.franka.kinematics import PANDA_URDF
from langcost.world.objects import OBJECTS
from langcost.world.render import TABLE_RGB
from langcost.world.scene import Scene

# collision groups: the table, the arm and the objects (with clutter) each collide with both others
GROUP_TABLE, GROUP_ARM, GROUP_OBJECTS = 1, 2, 4
TABLE_THICKNESS_M = 0.04
TOP_LAYER_M = 0.002  # thickness of the label stripe and accent disc on an object's top
LABEL_LONG, LABEL_SHORT = 0.5, 0.6  # label stripe: fraction of the long / short side (as the 2-D render)
ACCENT_OFFSET = 0.38  # accent centre along the object's +x, fraction of its width
ACCENT_RADIUS = 0.1  # accent radius, fraction of the shorter side
ROUNDED_RADIUS = 0.2  # corner radius of "rounded" objects, fraction of the shorter side
CLUTTER_SEED_OFFSET = 7_919  # decorrelates clutter and unseen yaws from the scene's own draws
UNSEEN_SEED_OFFSET = 104_729
PLACEMENT_TRIES = 200


@dataclass(frozen=True)
class ClutterItem:
    """A pybullet_data model used as clutter, with its footprint radius for placement."""

    urdf: str
    scale: float
    radius_m: float  # radius of a disc that covers its footprint at this scale
    rgba: tuple[float, float, float, float] | None = None


# radii: half the diagonal of each model's bounding box at its scale, rounded up
CLUTTER_ITEMS: tuple[ClutterItem, ...] = (
    ClutterItem("objects/mug.urdf", 0.7, 0.06),
    ClutterItem("cube_small.urdf", 0.8, 0.03, (0.3, 0.7, 0.3, 1.0)),
    ClutterItem("jenga/jenga.urdf", 0.6, 0.05),
    ClutterItem("tray/traybox.urdf", 0.2, 0.09),
    ClutterItem("lego/lego.urdf", 1.5, 0.04),
)


Part = tuple[int, tuple[int, int, int], list[float], dict[str, object]]  # shape type, colour, position, sizes


@dataclass(frozen=True)
class ObjectPose:
    """Where an object really stands in the simulator: workspace xy and yaw in degrees."""

    key: str
    x: float
    y: float
    yaw_deg: float

    def corners(self) -> np.ndarray:
        """(4, 2) footprint corners in workspace metres, counter-clockwise."""
        spec = OBJECTS[self.key]
        hw, hd = spec.width_m / 2, spec.depth_m / 2
        local = np.array([[-hw, -hd], [hw, -hd], [hw, hd], [-hw, hd]])
        c, s = math.cos(math.radians(self.yaw_deg)), math.sin(math.radians(self.yaw_deg))
        rot = np.array([[c, -s], [s, c]])
        return local @ rot.T + np.array([self.x, self.y])

    def contains(self, xy: np.ndarray) -> np.ndarray:
        """(..., 2) workspace points -> (...) True inside the footprint rectangle."""
        spec = OBJECTS[self.key]
        d = np.asarray(xy, np.float64) - np.array([self.x, self.y])
        c, s = math.cos(math.radians(self.yaw_deg)), math.sin(math.radians(self.yaw_deg))
        u = d[..., 0] * c + d[..., 1] * s
        v = -d[..., 0] * s + d[..., 1] * c
        return (np.abs(u) <= spec.width_m / 2) & (np.abs(v) <= spec.depth_m / 2)


@dataclass
class SceneBodies:
    """pybullet body ids of one built scene."""

    table: int
    robot: int
    objects: list[int]
    clutter: list[int]
    poses: list[ObjectPose]
    clutter_xy: list[tuple[float, float]]


def rgba(rgb: tuple[int, int, int]) -> list[float]:
    return [c / 255.0 for c in rgb] + [1.0]


OVERLAP_SAMPLES = 16  # per side of the grid that estimates how much two footprints overlap


def _overlap_fraction(a: ObjectPose, b: ObjectPose) -> float:
    """Fraction of ``a``'s footprint inside ``b``'s, estimated on a grid over ``a``."""
    spec = OBJECTS[a.key]
    u = (np.arange(OVERLAP_SAMPLES) + 0.5) / OVERLAP_SAMPLES - 0.5
    uu, vv = np.meshgrid(u * spec.width_m, u * spec.depth_m)
    c, s = math.cos(math.radians(a.yaw_deg)), math.sin(math.radians(a.yaw_deg))
    pts = np.stack([a.x + uu * c - vv * s, a.y + uu * s + vv * c], axis=-1)
    return float(b.contains(pts).mean())


def object_poses(scene: Scene, cfg: FrankaConfig) -> list[ObjectPose]:
    """The yaw each object gets in the simulator.

    Without ``unseen_poses`` this is the scene's own yaw (a multiple of 90).
    With it, each yaw is offset by a seeded angle whose size lies in
    [unseen_yaw_min_deg, unseen_yaw_max_deg], so never a multiple of 90; an
    offset that would make two footprints overlap is redrawn, and where every
    draw overlaps (objects placed nearly touching) the least overlapping one
    is kept.
    """
    poses = [ObjectPose(o.key, o.x, o.y, float(o.yaw_deg)) for o in scene.objects]
    if not cfg.unseen_poses:
        return poses
    rng = np.random.default_rng(scene.seed + UNSEEN_SEED_OFFSET)
    out: list[ObjectPose] = []
    for pose in poses:
        best, best_overlap = pose, math.inf
        for _ in range(PLACEMENT_TRIES):
            offset = rng.uniform(cfg.unseen_yaw_min_deg, cfg.unseen_yaw_max_deg) * rng.choice((-1.0, 1.0))
            cand = ObjectPose(pose.key, pose.x, pose.y, pose.yaw_deg + float(offset))
            overlap = sum(_overlap_fraction(cand, o) for o in out)
            if overlap < best_overlap:
                best, best_overlap = cand, overlap
            if overlap == 0.0:
                break
        out.append(best)  # the bodies are static: a residual overlap is only visual
    return out


def clutter_positions(scene: Scene, cfg: FrankaConfig, poses: list[ObjectPose]) -> list[tuple[int, float, float]]:
    """(item index, x, y) of each clutter item, in free workspace away from the objects, from the scene seed."""
    if not cfg.clutter or cfg.clutter_count == 0:
        return []
    rng = np.random.default_rng(scene.seed + CLUTTER_SEED_OFFSET)
    size = scene.config.size_m
    order = rng.permutation(len(CLUTTER_ITEMS))
    placed: list[tuple[int, float, float]] = []
    for k in range(cfg.clutter_count):
        item_i = int(order[k % len(order)])
        r = CLUTTER_ITEMS[item_i].radius_m + cfg.clutter_margin_m
        for _ in range(PLACEMENT_TRIES):
            x, y = (float(v) for v in rng.uniform(r, size - r, size=2))
            if any(_near_rect(pose, x, y, r) for pose in poses):
                continue
            if any(_disc_hits(x, y, r, ox, oy, CLUTTER_ITEMS[oi].radius_m) for oi, ox, oy in placed):
                continue
            placed.append((item_i, x, y))
            break
    return placed


def _disc_hits(x: float, y: float, r: float, ox: float, oy: float, orad: float) -> bool:
    return math.hypot(x - ox, y - oy) < r + orad


def _near_rect(pose: ObjectPose, x: float, y: float, r: float) -> bool:
    """True if the disc (x, y, r) touches the footprint (distance from the rectangle < r)."""
    spec = OBJECTS[pose.key]
    c, s = math.cos(math.radians(pose.yaw_deg)), math.sin(math.radians(pose.yaw_deg))
    dx, dy = x - pose.x, y - pose.y
    u, v = dx * c + dy * s, -dx * s + dy * c
    du = max(abs(u) - spec.width_m / 2, 0.0)
    dv = max(abs(v) - spec.depth_m / 2, 0.0)
    return math.hypot(du, dv) < r


PANDA_REACH_M = 0.855  # the Panda's reach from its base axis (Franka Emika's datasheet)


def check_scene(scene: Scene, cfg: FrankaConfig) -> None:
    """Raise ValueError naming the object and the reason when a scene cannot be built on this table."""
    size = scene.config.size_m
    ox, oy = cfg.table_origin
    for i, o in enumerate(scene.objects):
        if o.key not in OBJECTS:
            raise ValueError(f"object {o.key!r}: not a known object ({', '.join(OBJECTS)})")
        hx, hy = o.half_extents
        if o.x - hx < 0 or o.y - hy < 0 or o.x + hx > size or o.y + hy > size:
            raise ValueError(f"object {o.key!r} at ({o.x:.3f}, {o.y:.3f}): its footprint leaves the {size} m table")
        if math.hypot(ox + o.x, oy + o.y) > PANDA_REACH_M:
            raise ValueError(f"object {o.key!r} at ({o.x:.3f}, {o.y:.3f}): beyond the arm's {PANDA_REACH_M} m reach")
        for other in scene.objects[i + 1 :]:
            if o.overlaps(other):
                raise ValueError(f"objects {o.key!r} and {other.key!r} overlap")


class SceneBuilder:
    """Creates the table, the Panda and a scene's objects in one pybullet client."""

    def __init__(self, client: int, cfg: FrankaConfig, size_m: float) -> None:
        self.client = client
        self.cfg = cfg
        self.size_m = size_m
        # shapes are made once per object kind and shared by its bodies, so swapping scenes
        # (set_scene, thousands of times in an evaluation) does not pile up shapes in the client
        self._shapes: dict[str, tuple[int, list[int]]] = {}
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=client)

    # ---- static parts ---------------------------------------------------
    def table(self) -> int:
        """A box whose top is at ``table_height_m``, under the base and the whole workspace."""
        ox, oy = self.cfg.table_origin
        m = self.cfg.table_margin_m
        x0, x1 = min(0.0, ox) - m, max(0.0, ox + self.size_m) + m
        y0, y1 = min(0.0, oy) - m, max(0.0, oy + self.size_m) + m
        half = [(x1 - x0) / 2, (y1 - y0) / 2, TABLE_THICKNESS_M / 2]
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=self.client)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=rgba(TABLE_RGB), physicsClientId=self.client)
        centre = [(x0 + x1) / 2, (y0 + y1) / 2, self.cfg.table_height_m - TABLE_THICKNESS_M / 2]
        body = p.createMultiBody(0, col, vis, basePosition=centre, physicsClientId=self.client)
        p.setCollisionFilterGroupMask(body, -1, GROUP_TABLE, GROUP_ARM | GROUP_OBJECTS, physicsClientId=self.client)
        return body

    def robot(self) -> int:
        """The Panda, fixed at the base origin, colliding with the table and the objects."""
        body = p.loadURDF(PANDA_URDF, [0, 0, 0], useFixedBase=True, physicsClientId=self.client)
        for link in range(-1, p.getNumJoints(body, physicsClientId=self.client)):
            p.setCollisionFilterGroupMask(
                body, link, GROUP_ARM, GROUP_TABLE | GROUP_OBJECTS, physicsClientId=self.client
            )
        return body

    # ---- objects --------------------------------------------------------
    def table_pos(self, x: float, y: float, z: float) -> list[float]:
        ox, oy = self.cfg.table_origin
        return [ox + x, oy + y, self.cfg.table_height_m + z]

    def _visual(self, kind: int, rgb: tuple[int, int, int], pos: list[float], dims: dict[str, object]) -> int:
        return p.createVisualShape(
            kind, rgbaColor=rgba(rgb), visualFramePosition=pos, physicsClientId=self.client, **dims
        )

    @staticmethod
    def _parts(key: str) -> list[Part]:
        """(shape type, colour, position in the object frame, size kwargs) of each visual part.

        The outline follows the 2-D render: "rounded" is a box with rounded
        corners, "ellipse" a stadium filling the footprint; on top sit a label
        stripe along the long side and an accent disc towards the object's +x.
        """
        spec = OBJECTS[key]
        w, d = spec.width_m, spec.depth_m
        body_h = spec.height_m - TOP_LAYER_M
        zc = body_h / 2
        box, cyl = p.GEOM_BOX, p.GEOM_CYLINDER
        c = spec.body_rgb
        parts: list[Part] = []
        if spec.shape == "rounded":
            r = ROUNDED_RADIUS * min(w, d)
            parts.append((box, c, [0, 0, zc], {"halfExtents": [w / 2 - r, d / 2, zc]}))
            parts.append((box, c, [0, 0, zc], {"halfExtents": [w / 2, d / 2 - r, zc]}))
            for sx in (-1, 1):
                for sy in (-1, 1):
                    parts.append((cyl, c, [sx * (w / 2 - r), sy * (d / 2 - r), zc], {"radius": r, "length": body_h}))
        elif spec.shape == "ellipse":
            r = min(w, d) / 2
            long_x = w >= d
            core = [w / 2 - r, d / 2, zc] if long_x else [w / 2, d / 2 - r, zc]
            parts.append((box, c, [0, 0, zc], {"halfExtents": core}))
            for sgn in (-1, 1):
                pos = [sgn * (w / 2 - r), 0, zc] if long_x else [0, sgn * (d / 2 - r), zc]
                parts.append((cyl, c, pos, {"radius": r, "length": body_h}))
        else:
            parts.append((box, c, [0, 0, zc], {"halfExtents": [w / 2, d / 2, zc]}))
        top = body_h + TOP_LAYER_M / 2
        lw, ld = (LABEL_LONG * w, LABEL_SHORT * d) if w >= d else (LABEL_SHORT * w, LABEL_LONG * d)
        parts.append((box, spec.label_rgb, [0, 0, top], {"halfExtents": [lw / 2, ld / 2, TOP_LAYER_M / 2]}))
        accent = {"radius": ACCENT_RADIUS * min(w, d), "length": TOP_LAYER_M}
        parts.append((cyl, spec.accent_rgb, [ACCENT_OFFSET * w, 0, top], accent))
        return parts

    def _object_shapes(self, key: str) -> tuple[int, list[int]]:
        """(collision shape, visual parts) of one object kind, made on first use.

        The collision shape is made of the same primitives as the visual, so the arm hits exactly what the
        camera sees: a box round a rounded bottle would stick out at its corners, where the height map shows
        table and the planner's map lets the hand go."""
        if key not in self._shapes:
            parts = self._parts(key)
            col = p.createCollisionShapeArray(
                shapeTypes=[kind for kind, *_ in parts],
                halfExtents=[dims.get("halfExtents", [0.0, 0.0, 0.0]) for *_, dims in parts],
                radii=[dims.get("radius", 0.0) for *_, dims in parts],
                lengths=[dims.get("length", 0.0) for *_, dims in parts],
                collisionFramePositions=[pos for _, _, pos, _ in parts],
                physicsClientId=self.client,
            )
            # every part is a visual shape placed by its visual frame; the first is the base's (a base
            # without one would be drawn from its collision box), the rest become fixed links
            self._shapes[key] = (col, [self._visual(kind, rgb, pos, dims) for kind, rgb, pos, dims in parts])
        return self._shapes[key]

    def object_body(self, pose: ObjectPose) -> int:
        """One object as a static multibody of coloured primitives, at its pose on the table."""
        col, shapes = self._object_shapes(pose.key)
        n_links = len(shapes) - 1
        quat = p.getQuaternionFromEuler([0, 0, math.radians(pose.yaw_deg)])
        body = p.createMultiBody(
            baseMass=0,
            baseCollisionShapeIndex=col,
            baseVisualShapeIndex=shapes[0],
            basePosition=self.table_pos(pose.x, pose.y, 0.0),
            baseOrientation=quat,
            linkMasses=[0.0] * n_links,
            linkCollisionShapeIndices=[-1] * n_links,
            linkVisualShapeIndices=shapes[1:],
            linkPositions=[[0, 0, 0]] * n_links,
            linkOrientations=[[0, 0, 0, 1]] * n_links,
            linkInertialFramePositions=[[0, 0, 0]] * n_links,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * n_links,
            linkParentIndices=[0] * n_links,
            linkJointTypes=[p.JOINT_FIXED] * n_links,
            linkJointAxis=[[0, 0, 1]] * n_links,
            physicsClientId=self.client,
        )
        self._objects_group(body)
        return body

    def _objects_group(self, body: int) -> None:
        for link in range(-1, p.getNumJoints(body, physicsClientId=self.client)):
            p.setCollisionFilterGroupMask(
                body, link, GROUP_OBJECTS, GROUP_TABLE | GROUP_ARM, physicsClientId=self.client
            )

    def clutter_body(self, item: ClutterItem, x: float, y: float, yaw: float) -> int:
        """A pybullet_data model standing on the table at workspace (x, y), fixed in place."""
        quat = p.getQuaternionFromEuler([0, 0, yaw])
        body = p.loadURDF(
            item.urdf,
            self.table_pos(x, y, 0.0),
            quat,
            useFixedBase=True,
            globalScaling=item.scale,
            physicsClientId=self.client,
        )
        # rest it on the table: shift so the lowest point of its box is at the table top
        lo, _ = p.getAABB(body, -1, physicsClientId=self.client)
        pos = self.table_pos(x, y, 0.0)
        pos[2] += pos[2] - lo[2]
        p.resetBasePositionAndOrientation(body, pos, quat, physicsClientId=self.client)
        if item.rgba is not None:
            p.changeVisualShape(body, -1, rgbaColor=list(item.rgba), physicsClientId=self.client)
        self._objects_group(body)
        return body

    def populate(self, scene: Scene) -> tuple[list[int], list[int], list[ObjectPose], list[tuple[float, float]]]:
        """Add a scene's objects (and clutter if configured); returns their ids, poses and clutter xy.

        A scene that cannot be built raises ValueError (:func:`check_scene`) before anything is added.
        """
        check_scene(scene, self.cfg)
        poses = object_poses(scene, self.cfg)
        objects = [self.object_body(pose) for pose in poses]
        rng = np.random.default_rng(scene.seed + CLUTTER_SEED_OFFSET + 1)
        clutter, clutter_xy = [], []
        for item_i, x, y in clutter_positions(scene, self.cfg, poses):
            clutter.append(self.clutter_body(CLUTTER_ITEMS[item_i], x, y, float(rng.uniform(0, 2 * math.pi))))
            clutter_xy.append((x, y))
        return objects, clutter, poses, clutter_xy

    def build(self, scene: Scene) -> SceneBodies:
        table = self.table()
        robot = self.robot()
        objects, clutter, poses, clutter_xy = self.populate(scene)
        return SceneBodies(table, robot, objects, clutter, poses, clutter_xy)

    def remove(self, bodies: SceneBodies) -> None:
        """Take a scene's objects and clutter out, leaving table and robot."""
        for body in bodies.objects + bodies.clutter:
            p.removeBody(body, physicsClientId=self.client)
        bodies.objects, bodies.clutter, bodies.poses, bodies.clutter_xy = [], [], [], []
