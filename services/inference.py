"""``langcost inference``: answers corrections with batched language-cost inference.

Serves lc/correct: a CorrectRequest (id, text, envs) gets one CostPredictor
call per distinct text over every targeted env (requests arriving within the
batch window share it), publishes each env's maps on lc/env/{id}/lcost and
replies with one ack per env (ok with the kind, or that env's error). Keeps
the latest lc/env/{id}/observation and lc/env/{id}/state per env; asks
lc/perception/latest/{id} for envs it has not heard of yet. The model is
loaded once, before the liveliness token lc/alive/inference/<instance> appears.
"""

from __future__ import annotations

import argparse
import sys
import time

from langcost.config.stack import InferenceConfig, load
from langcost.stack import protocol, runtime
from langcost.stack.inference_step import InferenceCore, Pending
from langcost.stack.session import QueryFailed, query


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="langcost inference", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument(
        "--checkpoint",
        default=None,
        help="model checkpoint (LC_INFERENCE_CHECKPOINT; default: the model shipped for LC_INFERENCE_WORLD)",
    )
    p.add_argument(
        "--batch-window-ms", type=float, default=None, help="wait this long for requests to batch (default 3)"
    )
    runtime.add_common_args(p)
    return p


class InferenceService:
    def __init__(self, svc: runtime.Service, core: InferenceCore, cfg: InferenceConfig) -> None:
        self.svc, self.core, self.cfg = svc, core, cfg

    def take_input(self, item: runtime.Item, pending: list[tuple[Pending, runtime.Item]]) -> None:
        svc, core = self.svc, self.core
        try:
            if item.tag == "observation":
                env = protocol.env_of("observation", item.key)
                obs = protocol.Observation.decode(item.payload)
                runtime.check_env_matches("observation", env, obs.env)
                core.on_observation(obs)
            elif item.tag == "state":
                env = protocol.env_of("state", item.key)
                st = protocol.EnvState.decode(item.payload)
                runtime.check_env_matches("state", env, st.env)
                core.on_state(st)
            elif item.tag == "correct":
                req = protocol.CorrectRequest.decode(item.payload)
                pending.append((Pending(req, item.received), item))
        except protocol.ProtocolError as e:
            svc.reject(item, e)

    def fetch(self, envs: list[int]) -> None:
        """Ask perception for observations this service has not received yet."""
        sels = [protocol.pattern("latest")] if len(envs) > 4 else [protocol.key("latest", env=e) for e in envs]
        for sel in sels:
            try:
                for obs in query(self.svc.session, sel, None, protocol.Observation, timeout=self.cfg.fetch_timeout_s):
                    self.core.on_observation(obs)
            except (QueryFailed, protocol.ProtocolError) as e:
                self.svc.log.debug("perception has no %s: %s", sel, e)

    def publish_maps(self, lcosts: list[protocol.LanguageCostMsg]) -> None:
        """Each env's maps on its lcost key (blocking: a dropped map would be a correction lost)."""
        for lc in lcosts:
            self.svc.publish(protocol.key("lcost", env=lc.env), lc, block=True)

    def serve_batch(self, pending: list[tuple[Pending, runtime.Item]]) -> None:
        svc, core = self.svc, self.core
        missing = core.missing(p for p, _ in pending)
        if missing:
            self.fetch(missing)
        answers = core.answer([p for p, _ in pending], publish=self.publish_maps)
        for ans, (_, item) in zip(answers, pending, strict=True):
            self.publish_maps(ans.lcosts)  # maps first, so control may already hold them when the ack arrives
            svc.reply(item, protocol.key("correct"), ans.reply)
            ok = sum(a.ok for a in ans.reply.acks)
            svc.counters.inc("corrections")
            svc.counters.inc("acks_ok", ok)
            svc.counters.inc("acks_failed", len(ans.reply.acks) - ok)
            level = svc.log.info if ok == len(ans.reply.acks) and ok else svc.log.warning
            level(
                "correction %s %r%s: %d/%d envs ok, model %.1f ms, batch of %d%s",
                ans.request.id,
                ans.request.text[:80],
                " (preview)" if ans.request.preview else "",
                ok,
                len(ans.reply.acks),
                ans.reply.inference_ms,
                ans.reply.batch,
                ""
                if ok == len(ans.reply.acks)
                else f"; first error: {next((a.error for a in ans.reply.acks if not a.ok), 'no envs')}",
            )

    def run(self) -> None:
        svc = self.svc
        while not svc.stop.is_set():
            pending: list[tuple[Pending, runtime.Item]] = []
            for item in svc.inbox.take(0.2):
                self.take_input(item, pending)
            if not pending:
                continue
            deadline = time.monotonic() + self.cfg.batch_window_ms / 1e3
            while len(pending) < self.cfg.max_batch_requests and time.monotonic() < deadline:
                for item in svc.inbox.take(max(0.0, deadline - time.monotonic())):
                    self.take_input(item, pending)
            self.serve_batch(pending)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    log = runtime.setup_logging("inference", args.log_level)

    def body() -> int:
        import torch

        zc = runtime.zenoh_from_args(args)
        cfg = load(
            InferenceConfig,
            "inference",
            checkpoint=args.checkpoint,
            batch_window_ms=args.batch_window_ms,
            instance=args.instance,
        )
        runtime.log_config(log, zenoh=zc, inference=cfg)
        torch.set_num_threads(cfg.threads)
        from langcost.model.inference import CostPredictor

        t0 = time.perf_counter()
        predictor = CostPredictor(cfg.checkpoint or None, device=cfg.device, precision=cfg.precision, world=cfg.world)
        log.info(
            "model loaded in %.1f s (image %d px, encoder %s)",
            time.perf_counter() - t0,
            predictor.px,
            predictor.encoder.id,
        )
        core = InferenceCore(predictor, cfg)
        with runtime.Service("inference", cfg.instance, zc, log) as svc:
            svc.subscribe("observation", depth=cfg.observation_queue)
            svc.subscribe("state", depth=1)
            svc.serve("correct")
            service = InferenceService(svc, core, cfg)
            service.fetch(list(range(5)))  # whatever perception already has (wildcard)
            svc.announce()
            service.run()
        return 0

    return runtime.run_main(log, body)


if __name__ == "__main__":
    sys.exit(main())
