"""``langcost control``: batched MPPI control with Algorithm 1, one planner call for all its envs.

Listens to lc/env/{id}/state (plans once every env has a new state),
lc/env/{id}/observation (collision masks from perception) and
lc/env/{id}/lcost (applied once per correction id, in order, the moment it
arrives); publishes lc/env/{id}/cmd and lc/env/{id}/status (mode, corrections
in order with when each was applied, distance to goal, reached). Serves
lc/env/{id}/goal, lc/env/{id}/status, lc/env/{id}/costmap,
lc/control/clear and lc/control/remove (undo). Without --envs / LC_CONTROL_ENVS it controls every env the
simulator announces (lc/alive/env/*). With LC_CONTROL_STATE_DIR every change to an env is written there
(fsynced) before its status goes out, and a restarted control starts from it (langcost.stack.journal).
"""

from __future__ import annotations

import argparse
import queue
import sys
import threading
import time

from langcost.config import Algorithm1Config, PlannerConfig, WorldConfig
from langcost.config.stack import ControlConfig, load, parse_env_list
from langcost.stack import protocol, runtime
from langcost.stack.control_step import ControlCore
from langcost.stack.journal import ControlJournal
from langcost.stack.session import LiveEnvs, QueryFailed, alive, live_envs, query
from langcost.stack.sim_step import StepError


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="langcost control", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--envs", default=None, help="env ids, e.g. 0-15 or 0,2,3 (LC_CONTROL_ENVS; default: discover)")
    p.add_argument("--particles", type=int, default=None, help="MPPI particles (LC_PLANNER_PARTICLES, default 500)")
    runtime.add_common_args(p)
    return p


def discover(svc: runtime.Service, timeout: float) -> list[int]:
    """Env ids from the simulator's liveliness tokens (it declares them before its own)."""
    deadline = time.monotonic() + timeout
    svc.log.info("waiting for the simulator's env tokens (lc/alive/env/*)")
    while not svc.stop.is_set():
        if alive(svc.session, "sim", timeout=1.0):
            envs = live_envs(svc.session)
            if envs:
                return envs
        if time.monotonic() > deadline:
            raise ValueError(f"envs: no simulator announced environments within {timeout:.0f} s (set LC_CONTROL_ENVS)")
        svc.wait(0.2)
    return []


class ControlService:
    def __init__(self, svc: runtime.Service, core: ControlCore, journal: ControlJournal | None = None) -> None:
        self.svc, self.core, self.journal = svc, core, journal
        self.live: LiveEnvs | None = None  # every simulator's envs: requests about another shard's are left to it
        self.regrounded: queue.SimpleQueue[tuple[int, str, str, str, bool, str | None]] = queue.SimpleQueue()

    def persist(self, envs: set[int] | list[int]) -> None:
        """Write the changed envs to the store before anything shows the change (a status, a reply)."""
        if self.journal is not None and envs:
            self.svc.counters.inc("journal_writes", self.journal.save(self.core, envs))

    def publish_status(self, envs: list[int]) -> None:
        now = time.time()
        for e in envs:
            self.svc.publish(protocol.key("status", env=e), self.core.status(e, now))

    def elsewhere(self) -> set[int]:
        return self.live.ids() if self.live is not None else set()

    def foreign(self, item: runtime.Item) -> bool:
        """A request this shard leaves to another: a key of one env it does not run, or only other shards' envs."""
        elsewhere = self.elsewhere()
        if item.tag in ("goal", "status", "costmap"):
            return runtime.foreign_env(item.tag, item.key, self.core.envs, elsewhere)
        if item.tag in ("clear", "remove"):
            cls = protocol.ClearRequest if item.tag == "clear" else protocol.RemoveRequest
            return runtime.foreign_request(cls, item.payload, self.core.envs, elsewhere)
        return False

    def handle(self, item: runtime.Item) -> None:
        svc, core = self.svc, self.core
        try:
            if item.tag == "state":
                env = protocol.env_of("state", item.key)
                st = protocol.EnvState.decode(item.payload)
                runtime.check_env_matches("state", env, st.env)
                core.on_state(st, item.received)
            elif item.tag == "observation":
                env = protocol.env_of("observation", item.key)
                obs = protocol.Observation.decode(item.payload)
                runtime.check_env_matches("observation", env, obs.env)
                core.on_observation(obs)
            elif item.tag == "lcost":
                env = protocol.env_of("lcost", item.key)
                lc = protocol.LanguageCostMsg.decode(item.payload)
                runtime.check_env_matches("lcost", env, lc.env)
                # stored with the batch, before its status goes out; its maps are started with the burst's
                kind, new = core.on_lcost(lc, item.received, install=False)
                if new and self.journal is not None:
                    self.journal.arrived(lc)  # the store keeps its maps as they came
                if new:
                    svc.counters.inc("applied")
                    svc.log.info("env %d: applied %s %s %r", env, kind, lc.id, lc.text[:80])
            elif item.tag == "goal":
                env = protocol.env_of("goal", item.key)
                req = protocol.GoalRequest.decode(item.payload)
                core.set_goal(env, req.goal)
                self.persist(core.changed)
                svc.log.info("env %d: task goal %s", env, req.goal)
                svc.reply(item, protocol.key("goal", env=env), core.status(env))
            elif item.tag == "clear":
                req = protocol.ClearRequest.decode(item.payload)
                envs = core.clear(runtime.shard_envs(req.envs, core.envs, self.elsewhere()) or ())
                self.persist(core.changed)
                svc.log.info("cleared corrections of envs %s", envs)
                svc.reply(item, protocol.key("clear"), protocol.EnvList(envs=tuple(envs)))
            elif item.tag == "remove":
                req = protocol.RemoveRequest.decode(item.payload)
                own = runtime.shard_envs(req.envs, core.envs, self.elsewhere())
                results = core.remove(own or (), req.id)
                self.persist(core.changed)
                for res in results:
                    if res.removed is not None:
                        svc.log.info("env %d: removed %s", res.env, res.removed)
                svc.reply(item, protocol.key("remove"), protocol.RemoveReply(envs=tuple(results)))
            elif item.tag in ("status", "costmap"):
                protocol.expect_empty(item.payload, protocol.KEY_TEMPLATES[item.tag])
                envs = runtime.query_envs(item.tag, item.key, core.envs)
                for e in envs:
                    core._row(e)
                if not envs:
                    raise StepError(f"no env of this control matches {item.key}")
                make = core.status if item.tag == "status" else core.costmaps
                self.persist(core.changed)  # a status never shows what is not stored yet
                svc.reply_many(item, [(protocol.key(item.tag, env=e), make(e)) for e in envs])
        except (protocol.ProtocolError, StepError) as e:
            svc.reject(item, e)

    def reground(self) -> None:
        """Ask inference, off the control loop, to ground kept constraints again in envs showing a new scene.

        The answers come back through a queue and are taken here, on the loop's thread, so planning never
        waits on inference (which may be slow, or down).
        """
        due = self.core.due_regrounds()
        self.persist({env for env, *_ in due})
        for env, kept_id, new_id, text in due:
            threading.Thread(target=self._ask_inference, args=(env, kept_id, new_id, text), daemon=True).start()
        while True:
            try:
                env, kept_id, new_id, text, ok, why = self.regrounded.get_nowait()
            except queue.Empty:
                return
            self.core.on_reground(env, kept_id, new_id, ok, why)
            self.persist([env])
            self.svc.log.info(
                "env %d: kept %s %r %s", env, kept_id, text[:60], "grounded again" if ok else f"held: {why}"
            )

    def _ask_inference(self, env: int, kept_id: str, new_id: str, text: str) -> None:
        req = protocol.CorrectRequest(id=new_id, text=text, envs=(env,), stamp=time.time(), keep=True)
        try:
            replies = query(self.svc.session, protocol.key("correct"), req, protocol.CorrectReply, timeout=5.0)
            acks = [a for rep in replies for a in rep.acks if a.env == env]
            ok = bool(acks) and all(a.ok for a in acks)
            why = next((a.error for a in acks if not a.ok), None) if acks else "inference did not answer"
        except Exception as e:  # a failed ask leaves the constraint held, with the reason
            ok, why = False, f"inference: {e}"[:1000]
        self.regrounded.put((env, kept_id, new_id, text, ok, why))

    def tick(self) -> None:
        """One planning step for every env: commands out, then the statuses due."""
        svc, core = self.svc, self.core
        for cmd in core.step():
            svc.publish(protocol.key("cmd", env=cmd.env), cmd)
        svc.counters.inc("steps")
        self.persist(core.changed)  # a directive done, a waiting part released
        self.publish_status(core.status_due())

    def run(self) -> None:
        svc, core = self.svc, self.core
        period = core.world.dt
        budget = core.cfg.burst_budget * period
        while not svc.stop.is_set():
            started = time.monotonic()
            for item in svc.inbox.take(min(0.02, period / 4)):
                self.handle(item)
                if core.due() and time.monotonic() - started > budget:  # a burst (a 64-env broadcast) waits
                    self.tick()  # for the step, not the step for the burst
                    started = time.monotonic()
            core.install_ready()  # corrections whose maps were built since: they act from the next tick
            self.reground()
            if core.changed:  # a correction, goal or clear shows in the status at once, not at the next step
                self.persist(core.changed)
                self.publish_status(sorted(core.changed))
                core.changed.clear()
            if core.due():
                self.tick()


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    log = runtime.setup_logging("control", args.log_level)

    def body() -> int:
        import torch

        zc = runtime.zenoh_from_args(args)
        cfg = load(ControlConfig, "control", envs=args.envs, instance=args.instance)
        world_cfg = load(WorldConfig, "world")
        planner_cfg = load(PlannerConfig, "planner", particles=args.particles)
        algo_cfg = load(Algorithm1Config, "algo")
        runtime.log_config(log, zenoh=zc, control=cfg, world=world_cfg, planner=planner_cfg, algo=algo_cfg)
        torch.set_num_threads(cfg.threads)
        with runtime.Service("control", cfg.instance, zc, log) as svc:
            envs = parse_env_list(cfg.envs) or discover(svc, cfg.discover_timeout_s)
            if not envs:
                return 0
            core = ControlCore(envs, cfg, planner_cfg, world_cfg, algo_cfg)
            journal = ControlJournal(cfg.state_dir) if cfg.state_dir else None
            if journal is not None:
                restored = journal.restore(core)
                log.info(
                    "store %s: %d corrections back in %d envs", journal.path, sum(restored.values()), len(restored)
                )
            for name, depth, lossless in (
                ("state", 1, False),
                ("observation", cfg.observation_queue, False),
                ("lcost", cfg.lcost_queue, True),
            ):
                svc.subscribe(name, depth=depth, lossless=lossless, envs=envs)  # its own envs' keys only
            service = ControlService(svc, core, journal)
            service.live = LiveEnvs(svc.session)
            for name in ("goal", "clear", "remove", "status", "costmap"):
                svc.serve(name, skip=service.foreign)  # another shard's env: left to it at once
            try:
                for obs in query(svc.session, protocol.pattern("latest"), None, protocol.Observation, timeout=2.0):
                    if obs.env in core.row:
                        core.on_observation(obs)
            except (QueryFailed, protocol.ProtocolError) as e:
                log.info("no observations from perception yet (%s)", e)
            svc.announce()
            log.info(
                "controlling envs %s with %d particles",
                envs if len(envs) <= 8 else f"{envs[0]}-{envs[-1]}",
                planner_cfg.particles,
            )
            service.run()
        return 0

    return runtime.run_main(log, body)


if __name__ == "__main__":
    sys.exit(main())
