"""``langcost sim``: the simulator service (2-D world or pybullet Franka), N environments stepped together.

Steps at a fixed rate (real time, 1/dt of WorldConfig, unless --rate), and
publishes each env's state on lc/env/{id}/state every step while its robot
moves (at rest, every LC_SIM_REST_STATE_EVERY steps), and RGB-D camera frames
on lc/env/{id}/camera when a scene is set (start, reset) or asked for
(lc/sim/capture; every --camera-every steps if set). Takes commands on lc/env/{id}/cmd; a robot whose
commands stop for more than --watchdog steps is braked. Serves
lc/env/{id}/scene and lc/sim/reset. Liveliness: lc/alive/sim/<instance> and
one lc/alive/env/{id} per environment. With --envs-range A-B it is one shard
of a larger stack: it runs envs A..B only, and leaves requests about other
shards' envs to them.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

from langcost.config import WORLDS, FrankaConfig, WorldConfig
from langcost.config.stack import SimConfig, fmt_envs, load, parse_env_list
from langcost.stack import protocol, runtime
from langcost.stack.session import LiveEnvs
from langcost.stack.sim_step import SimCore, StepError, Ticker, sim_world


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="langcost sim", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--world", choices=WORLDS, default=None, help="LC_SIM_WORLD (default 2d)")
    p.add_argument("--envs", type=int, default=None, help="number of environments (LC_SIM_ENVS, default 4)")
    p.add_argument(
        "--envs-range",
        default=None,
        metavar="A-B",
        help="run env ids A..B, one shard of a larger stack (sets LC_SIM_FIRST_ENV and LC_SIM_ENVS)",
    )
    p.add_argument("--seed", type=int, default=None, help="env i shows scene seed+i (LC_SIM_SEED, default 0)")
    p.add_argument("--rate", type=float, default=None, help="steps per second, 0 = real time (LC_SIM_RATE_HZ)")
    p.add_argument(
        "--camera-every", type=int, default=None, help="frames every N steps too (default 0: on reset or request)"
    )
    p.add_argument(
        "--watchdog", type=int, default=None, help="brake after this many steps without a command (default 5)"
    )
    p.add_argument("--max-ticks", type=int, default=None, help="stop after this many steps (default: never)")
    runtime.add_common_args(p)
    return p


class SimService:
    """The receive -> decode -> SimCore -> encode -> publish loop."""

    def __init__(self, svc: runtime.Service, core: SimCore, live: LiveEnvs | None = None) -> None:
        self.svc, self.core = svc, core
        self.live = live  # every simulator's envs: a request about another shard's envs is left to it

    def publish_cameras(self, envs: list[int]) -> None:
        for e in envs:
            self.svc.publish(protocol.key("camera", env=e), self.core.camera(e), block=True)

    def publish_states(self, everyone: bool = False) -> None:
        for st in self.core.due_states(everyone):
            self.svc.publish(protocol.key("state", env=st.env), st)

    def elsewhere(self) -> set[int]:
        return self.live.ids() if self.live is not None else set()

    def foreign(self, item: runtime.Item) -> bool:
        """A query this shard leaves to another: one env's scene it does not run, or only other shards' envs."""
        if item.tag == "scene":
            return runtime.foreign_env("scene", item.key, self.core.env_ids, self.elsewhere())
        if item.tag in ("reset", "capture"):
            cls = protocol.ResetRequest if item.tag == "reset" else protocol.CaptureRequest
            return runtime.foreign_request(cls, item.payload, self.core.env_ids, self.elsewhere())
        return False

    def handle(self, item: runtime.Item) -> None:
        core, svc = self.core, self.svc
        try:
            if item.tag == "cmd":
                env = protocol.env_of("cmd", item.key)
                cmd = protocol.Command.decode(item.payload)
                runtime.check_env_matches("cmd", env, cmd.env)
                core.command(cmd)
            elif item.tag == "scene":
                protocol.expect_empty(item.payload, protocol.KEY_TEMPLATES["scene"])
                envs = runtime.query_envs("scene", item.key, core.env_ids)
                for e in envs:
                    core.check_env(e)
                svc.reply_many(item, [(protocol.key("scene", env=e), core.scene_info(e)) for e in envs])
            elif item.tag == "reset":
                req = protocol.ResetRequest.decode(item.payload)
                own = runtime.shard_envs(req.envs, core.env_ids, self.elsewhere())
                if own is None:
                    return
                rep = core.reset(req.replace(envs=own))
                svc.log.info("reset envs %s to seeds %s", list(rep.envs), list(rep.seeds))
                self.publish_states(everyone=True)
                self.publish_cameras(list(rep.envs))
                svc.reply(item, protocol.key("reset"), rep)
            elif item.tag == "capture":
                req = protocol.CaptureRequest.decode(item.payload)
                own = runtime.shard_envs(req.envs, core.env_ids, self.elsewhere())
                if own is None:
                    return
                envs = core.targets(own)
                self.publish_cameras(envs)
                svc.reply(item, protocol.key("capture"), protocol.EnvList(envs=tuple(envs)))
        except (protocol.ProtocolError, StepError) as e:
            svc.reject(item, e)

    def run(self, rate_hz: float, max_ticks: int) -> None:
        svc, core = self.svc, self.core
        ticker = Ticker(1.0 / rate_hz)
        self.publish_cameras(core.env_ids)
        while not svc.stop.is_set():
            deadline = time.monotonic() + max(0.0, ticker.delay())
            while not svc.stop.is_set():
                for item in svc.inbox.take(max(0.0, deadline - time.monotonic())):
                    self.handle(item)
                if time.monotonic() >= deadline:
                    break
            core.step()
            self.publish_states()
            if core.newly_braked:
                svc.log.warning(
                    "watchdog: braking envs %s (no command for more than %d steps)",
                    core.newly_braked,
                    core.cfg.watchdog_ticks,
                )
                svc.counters.inc("watchdog_brakes", len(core.newly_braked))
            if core.camera_due():
                self.publish_cameras(core.env_ids)
            svc.counters.inc("steps")
            if max_ticks and core.tick >= max_ticks:
                svc.log.info("reached %d steps", core.tick)
                break


def watch_uplink(svc: runtime.Service, core: SimCore, token: str) -> None:
    """Brake every robot while the liveliness token ``lc/alive/ENTITY/INSTANCE`` is gone (a cut-off host)."""
    import zenoh

    entity, instance = token.split("/")
    key = protocol.key("alive", entity=entity, instance=instance)
    core.uplink = False  # until the token is seen

    def on_token(sample: Any) -> None:
        up = sample.kind == zenoh.SampleKind.PUT
        if up != core.uplink:
            core.uplink = up
            what = "robots follow commands again" if up else "braking every robot"
            svc.log.warning("%s %s: %s", key, "back" if up else "gone", what)

    svc.watch_tokens(key, on_token)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    log = runtime.setup_logging("sim", args.log_level)

    def body() -> int:
        zc = runtime.zenoh_from_args(args)
        first, count = None, args.envs
        if args.envs_range is not None:
            ids = parse_env_list(args.envs_range)
            if ids != list(range(ids[0], ids[-1] + 1)):
                raise ValueError(f"--envs-range {args.envs_range!r}: expected one range of env ids, A-B")
            first, count = ids[0], len(ids)
        cfg = load(
            SimConfig,
            "sim",
            world=args.world,
            envs=count,
            first_env=first,
            seed=args.seed,
            rate_hz=args.rate,
            camera_every=args.camera_every,
            watchdog_ticks=args.watchdog,
            max_ticks=args.max_ticks,
            instance=args.instance,
        )
        world_cfg = load(WorldConfig, "world")
        franka_cfg = load(FrankaConfig, "franka") if cfg.world == "franka" else None
        runtime.log_config(log, zenoh=zc, sim=cfg, world=world_cfg)
        core = SimCore(sim_world(cfg, world_cfg, franka_cfg), cfg, world_cfg)
        rate = cfg.rate_hz or 1.0 / world_cfg.dt
        with runtime.Service("sim", cfg.instance, zc, log) as svc:
            svc.subscribe("cmd", depth=1, envs=core.env_ids)
            live = LiveEnvs(svc.session)
            service = SimService(svc, core, live)
            for name in ("scene", "reset", "capture"):
                svc.serve(name, skip=service.foreign)  # another shard's envs: left to it at once
            for e in core.env_ids:
                svc.announce("env", str(e))
            if cfg.brake_without:
                watch_uplink(svc, core, cfg.brake_without)
            svc.announce()
            log.info(
                "%s world, %d envs (%s, seeds %d-%d), %.1f steps/s",
                cfg.world,
                core.n,
                fmt_envs(core.env_ids),
                cfg.seed + core.first,
                cfg.seed + core.first + core.n - 1,
                rate,
            )
            service.run(rate, cfg.max_ticks)
        return 0

    return runtime.run_main(log, body)


if __name__ == "__main__":
    sys.exit(main())
