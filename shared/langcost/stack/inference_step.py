"""Inference without the network: correction requests in, one model call per text, per-env maps and acks out.

Requests that arrive together (within the service's batch window) and share a
text share one ``CostPredictor.predict`` call over the union of their
environments. Every targeted environment gets an ack: ok with the kind, or
the error for that env (unknown id, no observation yet, bad text, a text
that is not a correction, an object that env does not see, model failure),
so a correction is never dropped silently. Grounding is per env: a
correction about the bleach applies where perception sees a bleach bottle
and is refused, with the reason, in every other targeted env.

A compound text ("go above the spam, then slow down") is split into its parts
(``language/compound.py``) and each part is answered as a correction of its own,
under the id ``ID.K``: one ack per part per env, and a part after a goal part
that env accepted carries that part's id in ``waits_for`` (and its map in
``after``), so control runs it once the goal is done. A request with ``keep``,
or worded as a standing order ("from now on, stay away from the mustard"),
marks its constraint maps ``keep``: control grounds them again after a reset.

A text refused only because the reader is unsure is asked back: its acks carry the reading it would apply
(``proposal``, in words) and the core remembers it under the request's id, so a later request with
``confirm`` set to that id applies exactly that reading, grounded per env like any correction. A request
with ``yes`` applies such a reading at once.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from langcost.config.stack import InferenceConfig, fmt_envs
from langcost.instructions import Kind
from langcost.language.compound import split_parts, standing_order
from langcost.language.grounding import describe, ground
from langcost.language.intent import Intent
from langcost.model.inference import Prediction, validate_text
from langcost.stack import protocol


class PredictorLike(Protocol):
    @property
    def px(self) -> int: ...

    def read(self, text: str) -> Intent | None: ...

    def wording(self, intent: Intent) -> str: ...

    def predict(
        self,
        text: str,
        images: np.ndarray,
        robot_xy: np.ndarray,
        size_m: float = 0.5,
        intent: Intent | None = None,
        object_xy: Sequence[Mapping[str, Sequence[float]]] | None = None,
    ) -> list[Prediction]: ...


Publish = Callable[[list[protocol.LanguageCostMsg]], None]  # sends maps to control as soon as they are made


@dataclass
class Pending:
    request: protocol.CorrectRequest
    received: float  # inference clock at arrival


@dataclass(frozen=True)
class Question:
    """A reading asked back about: what ``confirm`` applies, and where it was said."""

    intent: Intent  # the proposed reading, ready to apply
    wording: str  # the reading in words, as the ack proposed it
    envs: tuple[int, ...]  # the envs the refused request targeted (empty: every env)
    keep: bool


@dataclass
class Answer:
    """What the service sends for one request: the maps to publish (first), then the reply."""

    request: protocol.CorrectRequest
    reply: protocol.CorrectReply
    lcosts: list[protocol.LanguageCostMsg] = field(default_factory=list)


class InferenceCore:
    """Latest observations and states per env, and the batching of requests into model calls."""

    def __init__(self, predictor: PredictorLike, cfg: InferenceConfig, clock: Callable[[], float] = time.time) -> None:
        self.predictor, self.cfg, self.clock = predictor, cfg, clock
        self.observations: dict[int, protocol.Observation] = {}
        self.states: dict[int, protocol.EnvState] = {}
        self.model_calls = 0
        self.questions: OrderedDict[str, Question] = OrderedDict()  # correction id -> its question, oldest first

    # ---- inputs -----------------------------------------------------------
    def on_observation(self, obs: protocol.Observation) -> None:
        old = self.observations.get(obs.env)
        if old is None or obs.tick >= old.tick or obs.scene_seed != old.scene_seed:
            self.observations[obs.env] = obs

    def on_state(self, st: protocol.EnvState) -> None:
        old = self.states.get(st.env)
        if old is None or st.tick >= old.tick or st.scene_seed != old.scene_seed:
            self.states[st.env] = st

    def known_envs(self) -> set[int]:
        return set(self.observations) | set(self.states)

    def targets(self, req: protocol.CorrectRequest) -> list[int]:
        """The request's envs in order without repeats; empty means every env with an observation."""
        return list(dict.fromkeys(req.envs)) if req.envs else sorted(self.observations)

    def missing(self, pending: Iterable[Pending]) -> list[int]:
        """Targeted envs without an observation (the service asks perception for them)."""
        out: set[int] = set()
        for p in pending:
            out.update(e for e in self.targets(p.request) if e not in self.observations)
        return sorted(out)

    def robot_xy(self, env: int) -> tuple[float, float]:
        """The freshest position: the latest state if it is newer than the observation's."""
        obs = self.observations[env]
        st = self.states.get(env)
        if st is not None and st.tick >= obs.tick and st.scene_seed == obs.scene_seed:
            return st.position
        return obs.robot_xy

    def env_error(self, env: int) -> str:
        if env in self.states:
            return f"env {env}: no observation yet (perception has not published one)"
        return f"unknown env {env} (known envs: {fmt_envs(self.known_envs())})"

    # ---- the batch --------------------------------------------------------
    def parts(self, text: str, intents: dict[str, Intent | None] | None = None) -> list[str]:
        """A text's parts (``[text]`` for one correction, or a text the model would refuse anyway).

        ``intents`` caches the readings by validated text, so the answer does not read a part twice.
        """
        try:
            text = validate_text(text)
        except ValueError:
            return [text]
        cache = {} if intents is None else intents

        def reads(part: str) -> bool:
            try:
                key = validate_text(part)
                if key not in cache:
                    cache[key] = self.predictor.read(key)
            except Exception:  # a reader failure is reported when the part is answered
                return False
            intent = cache[key]
            return intent is not None and intent.ok

        return split_parts(text, reads)

    def answer(self, batch: list[Pending], publish: Publish | None = None) -> list[Answer]:
        """Every request's parts answered together (one model call per distinct part text); an Answer per request.

        With ``publish``, a call over more than ``cfg.stream_envs`` envs runs in parts and hands each part's maps
        to ``publish`` as they are ready (a compound text's first part only: a later part's maps say which goal
        they wait for, known once every part is answered); those maps are not in the Answers' ``lcosts``.
        """
        expanded: list[Pending] = []
        streamed: list[bool] = []  # per expanded entry: its maps may go out before the answer
        owners: list[tuple[int, int, str]] = []  # (request, part, part text) per expanded entry
        intents: dict[str, Intent | None] = {}
        for i, p in enumerate(batch):
            if p.request.confirm is not None and p.request.confirm in self.questions:
                p = self.confirmed(p, intents)
            text, standing = standing_order(p.request.text)
            keep = p.request.keep or standing
            parts = self.parts(text, intents)
            if p.request.yes:
                parts = [self.accepted(part, intents) for part in parts]
            for k, part in enumerate(parts):
                cid = p.request.id if len(parts) == 1 else part_id(p.request.id, k)
                if (cid, part, keep) == (p.request.id, p.request.text, p.request.keep):
                    expanded.append(p)
                else:
                    expanded.append(Pending(p.request.replace(id=cid, text=part, keep=keep), p.received))
                owners.append((i, k, part))
                streamed.append(publish is not None and k == 0 and not p.request.preview)
        answers = self._answer_texts(expanded, intents, streamed, publish)
        mine: list[list[tuple[int, str, Answer]]] = [[] for _ in batch]
        for (i, k, part), ans in zip(owners, answers, strict=True):
            mine[i].append((k, part, ans))
        return [merge_parts(p, m) for p, m in zip(batch, mine, strict=True)]

    def confirmed(self, p: Pending, intents: dict[str, Intent | None]) -> Pending:
        """A ``confirm`` request as the correction its question proposed: that reading, in its words."""
        assert p.request.confirm is not None
        q = self.questions[p.request.confirm]
        intents[validate_text(q.wording)] = q.intent
        req = p.request.replace(text=q.wording, envs=p.request.envs or q.envs, keep=p.request.keep or q.keep)
        return Pending(req.replace(confirm=None), p.received)

    def accepted(self, part: str, intents: dict[str, Intent | None]) -> str:
        """A part said with ``yes``: an unsure reading becomes its proposal (in its words); others stay."""
        try:
            key = validate_text(part)
        except ValueError:
            return part
        if key not in intents:
            try:
                intents[key] = self.predictor.read(key)
            except Exception:  # reported when the part is answered
                return part
        intent = intents[key]
        if intent is None or not intent.unsure:
            return part
        proposed = intent.proposed()
        wording = validate_text(self.predictor.wording(proposed))
        intents[wording] = proposed
        return wording

    def ask(self, p: Pending, intent: Intent) -> str:
        """Remember the question an unsure reading asks; its proposal in words."""
        wording = self.predictor.wording(intent.proposed())
        self.questions[p.request.id] = Question(intent.proposed(), wording, p.request.envs, p.request.keep)
        self.questions.move_to_end(p.request.id)
        while len(self.questions) > self.cfg.max_questions:
            self.questions.popitem(last=False)
        return wording

    def _answer_texts(
        self,
        batch: list[Pending],
        intents: dict[str, Intent | None],
        streamed: list[bool] | None = None,
        publish: Publish | None = None,
    ) -> list[Answer]:
        """One model call per distinct text over all envs the batch targets; an Answer per request.

        ``intents`` holds the readings already made (by validated text) and gains the new ones; entries marked
        in ``streamed`` have their maps handed to ``publish`` part by part (see :meth:`answer`).
        """
        acks: list[dict[int, protocol.Ack]] = [{} for _ in batch]
        texts: list[str | None] = []
        groups: dict[tuple[str, float], list[int]] = {}  # (text, size_m) -> envs, in first-seen order
        for i, p in enumerate(batch):
            if p.request.confirm is not None:  # a question answer() did not find
                texts.append(None)
                for e in self.targets(p.request):
                    acks[i][e] = protocol.Ack(
                        env=e,
                        ok=False,
                        error=f"no question {p.request.confirm!r} to confirm (it was never asked back, or inference "
                        "restarted since): say the correction again",
                    )
                continue
            try:
                text = validate_text(p.request.text)
                if text not in intents:
                    intents[text] = self.predictor.read(text)
            except ValueError as exc:
                texts.append(None)
                for e in self.targets(p.request):
                    acks[i][e] = protocol.Ack(env=e, ok=False, error=str(exc))
                continue
            except Exception as exc:  # the reader must not take the service down either
                texts.append(None)
                for e in self.targets(p.request):
                    acks[i][e] = protocol.Ack(
                        env=e, ok=False, error=f"reading the text failed: {type(exc).__name__}: {exc}"[:1000]
                    )
                continue
            texts.append(text)
            intent = intents[text]
            if intent is not None and not intent.ok:
                texts[-1] = None
                error, wording = f"{intent.error}: {text[:80]!r}", ""
                if intent.unsure:
                    wording = self.ask(p, intent)
                    error += f"; did you mean: {wording}? (lc-client confirm {p.request.id})"
                for e in self.targets(p.request):
                    acks[i][e] = protocol.Ack(env=e, ok=False, error=error, reading=describe(intent), proposal=wording)
                continue
            for e in self.targets(p.request):
                if e not in self.observations:
                    acks[i][e] = protocol.Ack(env=e, ok=False, error=self.env_error(e))
                    continue
                why = ground(intent, self.observations[e].objects) if intent is not None else None
                if why is not None:
                    assert intent is not None
                    acks[i][e] = protocol.Ack(env=e, ok=False, error=f"env {e}: {why}", reading=describe(intent))
                    continue
                g = groups.setdefault((text, self.observations[e].size_m), [])
                if e not in g:
                    g.append(e)
        preds: dict[tuple[str, float, int], Prediction] = {}
        failures: dict[tuple[str, float], str] = {}
        model_ms = 0.0
        step = self.cfg.stream_envs if publish is not None and self.cfg.stream_envs > 0 else 0
        for (text, size_m), envs in groups.items():
            for part in [envs] if not step else [envs[k : k + step] for k in range(0, len(envs), step)]:
                t0 = time.perf_counter()
                try:
                    images = np.stack([self.observations[e].image for e in part])
                    xy = np.array([self.robot_xy(e) for e in part], np.float32)
                    seen = [self.observations[e].seen() for e in part]
                    out = self.predictor.predict(text, images, xy, size_m, intent=intents.get(text), object_xy=seen)
                    if len(out) != len(part):
                        raise RuntimeError(f"model returned {len(out)} predictions for {len(part)} envs")
                    for e, pr in zip(part, out, strict=True):
                        preds[(text, size_m, e)] = pr
                except Exception as exc:  # the model must not take the service down; every env hears why
                    failures[(text, size_m)] = f"model failed: {type(exc).__name__}: {exc}"[:1000]
                model_ms += (time.perf_counter() - t0) * 1e3
                self.model_calls += 1
                if (text, size_m) in failures:
                    break
                if publish is not None and streamed is not None and step and len(envs) > step:
                    self._stream(batch, texts, acks, streamed, intents, preds, (text, size_m), part, publish)
        answers = []
        for i, p in enumerate(batch):
            answers.append(
                self._answer_one(
                    p,
                    texts[i],
                    acks[i],
                    preds,
                    failures,
                    model_ms,
                    len(batch),
                    intents.get(texts[i]) if texts[i] is not None else None,
                )
            )
        return answers

    def _stream(
        self,
        batch: list[Pending],
        texts: list[str | None],
        acks: list[dict[int, protocol.Ack]],
        streamed: list[bool],
        intents: dict[str, Intent | None],
        preds: dict[tuple[str, float, int], Prediction],
        group: tuple[str, float],
        part: list[int],
        publish: Publish,
    ) -> None:
        """Publish the maps of one part of a model call for every streamed entry of its text; their acks noted."""
        text, size_m = group
        msgs = []
        for i, p in enumerate(batch):
            if not streamed[i] or texts[i] != text:
                continue
            targets = set(self.targets(p.request))
            intent = intents.get(text)
            reading = describe(intent) if intent is not None else ""
            for e in part:
                if e in targets and e not in acks[i] and self.observations[e].size_m == size_m:
                    msg, ack = self._lcost(p, text, e, preds[(text, size_m, e)], reading)
                    msgs.append(msg)
                    acks[i][e] = ack
        if msgs:
            publish(msgs)

    def _lcost(
        self, p: Pending, text: str, env: int, pr: Prediction, reading: str
    ) -> tuple[protocol.LanguageCostMsg, protocol.Ack]:
        """One env's maps for control, and its ack."""
        req = p.request
        now = self.clock()
        latency = max(0.0, (now - p.received) * 1e3)
        lc = pr.language_cost(req.id, text, self.cfg.cost_px)
        msg = protocol.LanguageCostMsg(
            env=env,
            id=req.id,
            text=text,
            kind=pr.kind,
            position=lc.position.astype(np.float32),
            velocity=lc.velocity.astype(np.float32),
            mask=(lc.mask > 0.5).astype(np.uint8),
            said_stamp=req.stamp,
            received_stamp=p.received,
            published_stamp=now,
            inference_ms=latency,
            keep=req.keep and pr.kind == Kind.CONSTRAINT,
        )
        return msg, protocol.Ack(env=env, ok=True, kind=pr.kind, latency_ms=latency, reading=reading)

    def _answer_one(
        self,
        p: Pending,
        text: str | None,
        acks: dict[int, protocol.Ack],
        preds: dict[tuple[str, float, int], Prediction],
        failures: dict[tuple[str, float], str],
        model_ms: float,
        batch: int,
        intent: Intent | None = None,
    ) -> Answer:
        req = p.request
        reading = describe(intent) if intent is not None else ""
        lcosts: list[protocol.LanguageCostMsg] = []
        previews: list[protocol.Preview] = []
        if text is not None:
            for e in self.targets(req):
                if e in acks:
                    continue
                obs = self.observations[e]
                k = (text, obs.size_m)
                if k in failures:
                    acks[e] = protocol.Ack(env=e, ok=False, error=failures[k])
                    continue
                pr = preds[(text, obs.size_m, e)]
                now = self.clock()
                latency = max(0.0, (now - p.received) * 1e3)
                if req.preview:
                    if len(previews) < self.cfg.max_preview_envs:
                        previews.append(
                            protocol.Preview(
                                env=e,
                                size_m=obs.size_m,
                                robot_xy=self.robot_xy(e),
                                image=obs.image,
                                position=pr.position.astype(np.float32),
                                velocity=pr.velocity.astype(np.float32),
                                mask=np.clip(pr.mask, 0, 1).astype(np.float32),
                                mask_low=pr.reading.low,
                                mask_high=pr.reading.high,
                            )
                        )
                        acks[e] = protocol.Ack(env=e, ok=True, kind=pr.kind, latency_ms=latency, reading=reading)
                    else:
                        acks[e] = protocol.Ack(
                            env=e, ok=False, error=f"preview is limited to {self.cfg.max_preview_envs} envs"
                        )
                    continue
                msg, acks[e] = self._lcost(p, text, e, pr, reading)
                lcosts.append(msg)
        ack_list = tuple(acks[e] for e in self.targets(req) if e in acks)
        published = self.clock()
        reply = protocol.CorrectReply(
            id=req.id,
            acks=ack_list,
            inference_ms=model_ms,
            received_stamp=p.received,
            published_stamp=published,
            batch=max(1, batch),
            previews=tuple(previews),
        )
        return Answer(request=req, reply=reply, lcosts=lcosts)


def part_id(request_id: str, k: int) -> str:
    """The id part ``k`` of a compound correction is applied under (within the id's 64 characters)."""
    return f"{request_id[:60]}.{k}"


def merge_parts(p: Pending, parts: list[tuple[int, str, Answer]]) -> Answer:
    """One request's Answer from its parts' answers: acks part by part, each naming the goal part it waits for."""
    req = p.request
    last_goal: dict[int, str] = {}  # env -> id of the latest goal part that env accepted
    acks: list[protocol.Ack] = []
    lcosts: list[protocol.LanguageCostMsg] = []
    previews: list[protocol.Preview] = []
    for k, text, ans in parts:
        cid = ans.request.id
        maps = {lc.env: lc for lc in ans.lcosts}
        for a in ans.reply.acks:
            after = last_goal.get(a.env) if a.ok else None
            acks.append(a.replace(id=cid, part=k, part_text=text, waits_for=after))
            if a.env in maps:
                lcosts.append(maps[a.env].replace(after=after))
            if a.ok and a.kind == Kind.GOAL:
                last_goal[a.env] = cid
        previews.extend(ans.reply.previews)
    first = parts[0][2].reply
    reply = first.replace(
        id=req.id,
        acks=tuple(acks),
        published_stamp=max(a.reply.published_stamp for _, _, a in parts),
        previews=tuple(previews[:16]),
    )
    return Answer(request=req, reply=reply, lcosts=lcosts)
