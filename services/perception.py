"""``langcost perception``: camera frames -> observations.

Listens to lc/env/{id}/camera (only the latest frame per env is kept) and
lc/env/{id}/state; publishes lc/env/{id}/observation: the model's image, the
robot position, the collision mask from the height channel (the camera, not
the simulator's object list) and the pixel map. Serves the latest
observation, with the newest robot position, at lc/perception/latest/{id}.
"""

from __future__ import annotations

import argparse
import sys

from langcost.config import FrankaConfig
from langcost.config.stack import PerceptionConfig, load, parse_env_list
from langcost.stack import protocol, runtime
from langcost.stack.perception_step import PerceptionCore
from langcost.stack.session import QueryFailed, query


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="langcost perception", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--envs", default=None, help="env ids to serve, e.g. 0-63 (LC_PERCEPTION_ENVS; default all)")
    p.add_argument("--height-threshold", type=float, default=None, help="obstacle height, metres (default 0.02)")
    runtime.add_common_args(p)
    return p


def handle(svc: runtime.Service, core: PerceptionCore, item: runtime.Item) -> None:
    """One camera frame, state or ``latest`` query."""
    try:
        if item.tag == "camera":
            env = protocol.env_of("camera", item.key)
            frame = protocol.CameraFrame.decode(item.payload)
            runtime.check_env_matches("camera", env, frame.env)
            obs = core.on_frame(frame)
            svc.publish(protocol.key("observation", env=env), obs, block=True)
            svc.counters.inc("observations")
        elif item.tag == "state":
            env = protocol.env_of("state", item.key)
            st = protocol.EnvState.decode(item.payload)
            runtime.check_env_matches("state", env, st.env)
            core.on_state(st)
        elif item.tag == "latest":
            protocol.expect_empty(item.payload, protocol.KEY_TEMPLATES["latest"])
            envs = runtime.query_envs("latest", item.key, sorted(core.observations))
            obs = [(e, core.latest(e)) for e in envs]
            missing = [e for e, o in obs if o is None]
            if missing or not obs:
                svc.reply_error(item, f"no observation for env {missing[0]} yet" if missing else "no observations yet")
                return
            svc.reply_many(item, [(protocol.key("latest", env=e), o) for e, o in obs if o is not None])
    except protocol.ProtocolError as e:
        svc.reject(item, e)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    log = runtime.setup_logging("perception", args.log_level)

    def body() -> int:
        zc = runtime.zenoh_from_args(args)
        cfg = load(
            PerceptionConfig,
            "perception",
            envs=args.envs,
            height_threshold_m=args.height_threshold,
            instance=args.instance,
        )
        mine = parse_env_list(cfg.envs) or None
        runtime.log_config(log, zenoh=zc, perception=cfg)
        core = PerceptionCore(cfg, load(FrankaConfig, "franka") if cfg.arm == "franka" else None)
        with runtime.Service("perception", cfg.instance, zc, log) as svc:
            svc.subscribe("camera", depth=cfg.camera_queue, envs=mine)
            svc.subscribe("state", depth=1, envs=mine)
            foreign = (lambda item: runtime.foreign_env("latest", item.key, mine, None)) if mine else None
            svc.serve("latest", skip=foreign)  # one env's query a shard does not run: left to its shard at once
            svc.announce()
            try:  # frames now rather than at the simulator's next camera step
                req = protocol.CaptureRequest(envs=tuple(mine or ()))
                query(svc.session, protocol.key("capture"), req, protocol.EnvList, timeout=2.0)
            except QueryFailed as e:
                log.warning("capture request failed: %s", e)
            while not svc.stop.is_set():
                for item in svc.inbox.take(0.2):
                    handle(svc, core, item)
        return 0

    return runtime.run_main(log, body)


if __name__ == "__main__":
    sys.exit(main())
