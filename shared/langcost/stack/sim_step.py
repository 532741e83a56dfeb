"""The simulator's step without the network: commands in, states and camera frames out.

The command watchdog lives here: a robot whose commands stopped arriving for
more than ``watchdog_ticks`` steps is braked (velocity zeroed, zero
acceleration) and reported ``braked`` until commands come back, so a dead or
hung control service can never leave a robot coasting. A robot control has
nothing for is *parked* (a park command): held still without a command every
step, and so without the watchdog, until the next command.

Work follows what changes: a robot's state goes out every step while it
is driven or braked, and every ``rest_state_every`` steps while it is parked (``due_states``); camera
frames go out when the scene changes (a reset) or someone asks (a capture),
since the objects of a scene do not move and the camera does not draw the
robot.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from langcost.config import FrankaConfig, WorldConfig
from langcost.config.stack import SimConfig
from langcost.stack import protocol
from langcost.stack.trajectory import TrajectoryRing
from langcost.world.interface import World
from langcost.world.render import Frame, PixelMap
from langcost.world.scene import generate_scene
from langcost.worlds import make_world

MOVED_M = 1e-5  # a robot whose position or velocity changed more than this (m, m/s) since its last state moved


class StepError(ValueError):
    """Input that is well-formed on the wire but makes no sense here (unknown env...)."""


def sim_world(cfg: SimConfig, world_cfg: WorldConfig, franka_cfg: FrankaConfig | None = None) -> World:
    """The simulator's world (``cfg.world``): env ``e`` (from ``first_env``, ``envs`` of them) shows ``seed + e``."""
    scenes = [generate_scene(cfg.seed + cfg.first_env + i, world_cfg) for i in range(cfg.envs)]
    return make_world(cfg.world, scenes, world_cfg, franka_cfg, image_px=cfg.image_px or world_cfg.image_px)


class SimCore:
    """N environments stepped together; commands held until replaced or stale.

    The world's row ``i`` is env ``first_env + i``: a shard of a larger stack runs a range of env ids, and
    every message names the env id, never the row.
    """

    def __init__(self, world: World, cfg: SimConfig, world_cfg: WorldConfig) -> None:
        self.world, self.cfg, self.world_cfg = world, cfg, world_cfg
        self.n = len(world.scenes)
        self.first = cfg.first_env
        self.env_ids = list(range(self.first, self.first + self.n))
        self.tick = 0
        self.seed = cfg.seed
        self.accel = np.zeros((self.n, 2), np.float64)
        self.last_cmd_tick = np.full(self.n, -(10**9), np.int64)  # no command yet: braked
        self.braked = np.ones(self.n, bool)
        self.parked = np.zeros(self.n, bool)
        self.blocked = np.zeros(self.n, bool)
        self.starts = np.array([s.starts[0] for s in world.scenes], np.float64)
        self.trajectories = TrajectoryRing(self.n, cfg.trajectory_max)
        self.world.set_positions(self.starts)
        for i in range(self.n):
            self.starts[i] = self.place(i)
        self.trajectories.append_all(self.starts)
        self.commands_taken = 0
        self.newly_braked: list[int] = []
        self._published: np.ndarray | None = None  # (N, 8) what each env's last published state said
        self._published_tick = np.full(self.n, -(10**9), np.int64)
        self.uplink = True  # False: the token of SimConfig.brake_without is gone, every robot is braked

    def place(self, row: int) -> np.ndarray:
        """The robot at the first of its scene's starts where it touches nothing (the first one if none is).

        A scene's starts are free for a point; the Franka arm hangs round its hand and may not fit at one.
        """
        gap = getattr(self.world, "object_gap", None)
        if gap is None:
            return self.starts[row]
        blocked = self.world.collision(row)  # the arm's map as perception will make it: the planner must start free
        pm = PixelMap(self.world_cfg.size_m, blocked.shape[0])

        def free(xy: np.ndarray) -> bool:
            c, r = pm.to_pixel(np.asarray(xy, np.float64)[None])[0]
            rc = min(max(int(r), 0), blocked.shape[0] - 1), min(max(int(c), 0), blocked.shape[1] - 1)
            return gap(row, 0.0) > 0.0 and not blocked[rc]

        if free(self.starts[row]):
            return self.starts[row]
        for st in self.world.scenes[row].starts[1:]:
            self.world.set_positions(np.array([st]), np.array([row]))
            if free(np.array(st)):
                return np.array(st, np.float64)
        self.world.set_positions(self.starts[row][None], np.array([row]))
        return self.starts[row]

    def check_env(self, env: int) -> int:
        """The world's row of ``env``; StepError naming this simulator's envs when it has no such env."""
        if not self.first <= env < self.first + self.n:
            raise StepError(f"unknown env {env}: this simulator runs envs {self.first}-{self.first + self.n - 1}")
        return env - self.first

    def command(self, cmd: protocol.Command) -> None:
        """Take a command; it acts from the next step until replaced or the watchdog fires."""
        r = self.check_env(cmd.env)
        self.accel[r] = (0.0, 0.0) if cmd.park else cmd.accel
        self.parked[r] = cmd.park
        self.last_cmd_tick[r] = self.tick
        self.commands_taken += 1

    def stale(self) -> np.ndarray:
        """(N,) True where the last command is older than the watchdog allows (all, while the uplink is gone);
        a parked robot is held still and needs no command until it moves again."""
        if not self.uplink:
            return np.ones(self.n, bool)
        return ((self.tick - self.last_cmd_tick) > self.cfg.watchdog_ticks) & ~self.parked

    def step(self) -> list[protocol.EnvState]:
        """Advance every env by dt; braking the ones whose commands went stale."""
        stale = self.stale()
        newly = stale & ~self.braked
        held = stale | self.parked
        accel = np.where(held[:, None], 0.0, self.accel)
        if held.any():
            self.world.brake(np.flatnonzero(held))
        self.braked = stale
        self.blocked = np.asarray(self.world.step(accel), bool)
        if held.any():
            self.world.brake(np.flatnonzero(held))  # stays put even if the physics drifts
        self.tick += 1
        self.trajectories.append_all(self.world.states[:, 0:2])
        self.newly_braked = [self.first + int(i) for i in np.flatnonzero(newly)]
        return self.states()

    def states(self, now: float | None = None, rows: np.ndarray | list[int] | None = None) -> list[protocol.EnvState]:
        """The states of the world's ``rows`` (None: every env)."""
        now = time.time() if now is None else now
        st = self.world.states
        return [
            protocol.EnvState(
                env=self.first + int(i),
                tick=self.tick,
                stamp=now,
                position=(float(st[i, 0]), float(st[i, 1])),
                velocity=(float(st[i, 2]), float(st[i, 3])),
                blocked=bool(self.blocked[i]),
                braked=bool(self.braked[i]),
                scene_seed=int(self.world.scenes[i].seed),
                parked=bool(self.parked[i]),
            )
            for i in (range(self.n) if rows is None else rows)
        ]

    def _signature(self) -> np.ndarray:
        """(N, 8) what a published state says, to tell a robot at rest from one that moved."""
        st = self.world.states
        flags = np.stack([self.blocked, self.braked, self.parked], axis=1).astype(np.float64)
        seeds = np.array([s.seed for s in self.world.scenes], np.float64)[:, None]
        return np.concatenate([np.asarray(st[:, 0:4], np.float64), flags, seeds], axis=1)

    def due_states(self, everyone: bool = False) -> list[protocol.EnvState]:
        """The states to publish now: every robot that is not parked (control answers each state with a
        command; a braked one shows the fault each step), every one whose state changed since it was last
        published (more than ``MOVED_M``), and a parked one each ``rest_state_every`` steps (``everyone``: all)."""
        sig = self._signature()
        due = np.ones(self.n, bool) if everyone or self._published is None else np.zeros(self.n, bool)
        if not due.all():
            assert self._published is not None
            moved = np.abs(sig - self._published).max(axis=1) > MOVED_M
            due = ~self.parked | moved | (self.tick - self._published_tick >= self.cfg.rest_state_every)
        rows = np.flatnonzero(due)
        if self._published is None:
            self._published = sig.copy()
        self._published[rows] = sig[rows]
        self._published_tick[rows] = self.tick
        return self.states(rows=rows)

    def scene_seed(self, env: int) -> int:
        return int(self.world.scenes[self.check_env(env)].seed)

    def frame(self, env: int) -> Frame:
        """The camera's view of one environment."""
        return self.world.frame(self.check_env(env))

    def camera(self, env: int, now: float | None = None) -> protocol.CameraFrame:
        r = self.check_env(env)
        f = self.world.frame(r)
        st = self.world.states[r]
        return protocol.CameraFrame(
            env=env,
            tick=self.tick,
            stamp=time.time() if now is None else now,
            scene_seed=int(self.world.scenes[r].seed),
            size_m=float(f.pixel_map.size_m),
            robot_xy=(float(st[0]), float(st[1])),
            rgb=np.ascontiguousarray(f.rgb, np.uint8),
            height=np.ascontiguousarray(f.height, np.float32),
        )

    def camera_due(self) -> bool:
        return self.cfg.camera_every > 0 and self.tick % self.cfg.camera_every == 0

    def targets(self, envs: tuple[int, ...]) -> list[int]:
        for e in envs:
            self.check_env(e)
        return list(dict.fromkeys(envs)) if envs else list(self.env_ids)

    def owned(self, envs: tuple[int, ...]) -> tuple[int, ...] | None:
        """A request's envs that this simulator runs: () for all, None when it names envs and none is here.

        A request to every shard names envs from all of them; each shard answers for its own.
        """
        if not envs:
            return ()
        mine = tuple(e for e in envs if self.first <= e < self.first + self.n)
        return mine or None

    def reset(self, req: protocol.ResetRequest) -> protocol.ResetReply:
        """New scenes ``seed + env`` for the listed envs (all if none), robots at their first start."""
        envs = self.targets(req.envs)
        if req.seed is not None:
            self.seed = req.seed
        scenes = {e: generate_scene(self.seed + e, self.world_cfg) for e in envs}
        check = getattr(self.world, "check_scene", None)
        for e, scene in scenes.items():  # refuse the whole request, naming why, before any env changes
            if check is not None:
                try:
                    check(scene)
                except ValueError as exc:
                    raise StepError(f"env {e}: scene {scene.seed} cannot be built: {exc}") from None
        seeds = []
        rows = [e - self.first for e in envs]
        for e, r in zip(envs, rows, strict=True):
            scene = scenes[e]
            self.world.set_scene(r, scene)
            self.starts[r] = scene.starts[0]
            self.trajectories.clear(r)
            seeds.append(scene.seed)
        idx = np.asarray(rows)
        self.world.set_positions(self.starts[idx], idx)
        for r in rows:
            self.starts[r] = self.place(r)
            self.trajectories.append(r, self.starts[r])
        return protocol.ResetReply(envs=tuple(envs), seeds=tuple(seeds))

    def scene_info(self, env: int) -> protocol.SceneInfo:
        r = self.check_env(env)
        s = self.world.scenes[r]
        traj = self.trajectories.positions(r)
        return protocol.SceneInfo(
            env=env,
            tick=self.tick,
            scene_seed=int(s.seed),
            size_m=float(s.config.size_m),
            objects=tuple(
                protocol.SceneObject(key=o.key, x=float(o.x), y=float(o.y), yaw_deg=int(o.yaw_deg)) for o in s.objects
            ),
            start=(float(self.starts[r, 0]), float(self.starts[r, 1])),
            trajectory=traj,
            view=self.world.view(r) if hasattr(self.world, "view") else np.zeros((0, 0, 3), np.uint8),
        )


class Ticker:
    """A fixed-rate clock: ``wait`` sleeps until the next tick; falling behind by more than a period resyncs."""

    def __init__(self, period_s: float, clock: Any = time.monotonic) -> None:
        self.period = period_s
        self.clock = clock
        self.next = clock()
        self.overruns = 0

    def delay(self) -> float:
        """Seconds until the next tick is due (<= 0: now), advancing the schedule."""
        now = self.clock()
        d = self.next - now
        self.next += self.period
        if d < -self.period:
            self.overruns += 1
            self.next = now + self.period
        return d
