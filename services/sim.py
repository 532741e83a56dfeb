"""``langcost sim``: the simulator service (2-D world or pybullet Franka), N environments stepped together.

Steps at a fixed rate (real time, 1/dt of WorldConfig, unless --rate), and
publishes every env's state each step on lc/env/{id}/state and RGB-D camera
frames every --camera-every steps (and on request, lc/sim/capture) on
lc/env/{id}/camera. Takes commands on lc/env/{id}/cmd; a robot whose
commands stop for more than --watchdog steps is braked. Serves
lc/env/{id}/scene and lc/sim/reset. Liveliness: lc/alive/sim/<instance> and
one lc/alive/env/{id} per environment.
"""

from __future__ import annotations

import argparse
import sys
import time

from langcost.config import FrankaConfig, WorldConfig
from langcost.config.stack import SimConfig, load
from langcost.stack import protocol, runtime
from langcost.stack.sim_step import SimCore, StepError, Ticker, sim_world


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="langcost sim", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--world", choices=["2d", "franka"], default=None, help="LC_SIM_WORLD (default 2d)")
    p.add_argument("--envs", type=int, default=None, help="number of environments (LC_SIM_ENVS, default 4)")
    p.add_argument("--seed", type=int, default=None, help="env i shows scene seed+i (LC_SIM_SEED, default 0)")
    p.add_argument("--rate", type=float, default=None, help="steps per second, 0 = real time (LC_SIM_RATE_HZ)")
    p.add_argument("--camera-every", type=int, default=None, help="camera frames every N steps, 0 = on request only")
    p.add_argument(
        "--watchdog", type=int, default=None, help="brake after this many steps without a command (default 5)"
    )
    p.add_argument("--max-ticks", type=int, default=None, help="stop after this many steps (default: never)")
    runtime.add_common_args(p)
    return p


class SimService:
    """The receive -> decode -> SimCore -> encode -> publish loop."""

    def __init__(self, svc: runtime.Service, core: SimCore) -> None:
        self.svc, self.core = svc, core

    def publish_cameras(self, envs: list[int]) -> None:
        for e in envs:
            self.svc.publish(protocol.key("camera", env=e), self.core.camera(e), block=True)

    def publish_states(self) -> None:
        for st in self.core.states():
            self.svc.publish(protocol.key("state", env=st.env), st)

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
                envs = runtime.query_envs("scene", item.key, list(range(core.n)))
                for e in envs:
                    core.check_env(e)
                svc.reply_many(item, [(protocol.key("scene", env=e), core.scene_info(e)) for e in envs])
            elif item.tag == "reset":
                req = protocol.ResetRequest.decode(item.payload)
                rep = core.reset(req)
                svc.log.info("reset envs %s to seeds %s", list(rep.envs), list(rep.seeds))
                self.publish_states()
                self.publish_cameras(list(rep.envs))
                svc.reply(item, protocol.key("reset"), rep)
            elif item.tag == "capture":
                req = protocol.CaptureRequest.decode(item.payload)
                envs = core.targets(req.envs)
                self.publish_cameras(envs)
                svc.reply(item, protocol.key("capture"), protocol.EnvList(envs=tuple(envs)))
        except (protocol.ProtocolError, StepError) as e:
            svc.reject(item, e)

    def run(self, rate_hz: float, max_ticks: int) -> None:
        svc, core = self.svc, self.core
        ticker = Ticker(1.0 / rate_hz)
        self.publish_cameras(list(range(core.n)))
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
                self.publish_cameras(list(range(core.n)))
            svc.counters.inc("steps")
            if max_ticks and core.tick >= max_ticks:
                svc.log.info("reached %d steps", core.tick)
                break


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    log = runtime.setup_logging("sim", args.log_level)

    def body() -> int:
        zc = runtime.zenoh_from_args(args)
        cfg = load(
            SimConfig,
            "sim",
            world=args.world,
            envs=args.envs,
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
            svc.subscribe("cmd", depth=1)
            for name in ("scene", "reset", "capture"):
                svc.serve(name)
            for e in range(core.n):
                svc.announce("env", str(e))
            svc.announce()
            log.info(
                "%s world, %d envs (seeds %d-%d), %.1f steps/s",
                cfg.world,
                core.n,
                cfg.seed,
                cfg.seed + core.n - 1,
                rate,
            )
            SimService(svc, core).run(rate, cfg.max_ticks)
        return 0

    return runtime.run_main(log, body)


if __name__ == "__main__":
    sys.exit(main())
