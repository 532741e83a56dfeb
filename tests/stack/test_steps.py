"""The services' pure steps, without zenoh: watchdog, perception, inference batching, control."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from langcost.config import Algorithm1Config, PlannerConfig, WorldConfig
from langcost.config.stack import ControlConfig, InferenceConfig, PerceptionConfig, SimConfig, fmt_envs
from langcost.language.intent import Intent
from langcost.model.inference import Prediction
from langcost.planner import goal_maps as goal_maps_mod
from langcost.stack import protocol
from langcost.stack.control_step import ControlCore
from langcost.stack.inference_step import InferenceCore, Pending
from langcost.stack.perception_step import PerceptionCore, observe, pixel_map
from langcost.stack.sim_step import SimCore, StepError, Ticker, sim_world
from langcost.world.render import collision_mask

WORLD = WorldConfig()


def sim(n: int = 2, watchdog: int = 3) -> SimCore:
    cfg = SimConfig(envs=n, watchdog_ticks=watchdog, camera_every=4)
    return SimCore(sim_world(cfg, WORLD), cfg, WORLD)


def cmd(env: int, ax: float, ay: float = 0.0, tick: int = 0) -> protocol.Command:
    return protocol.Command(env=env, tick=tick, stamp=1.0, accel=(ax, ay))


# ---- sim ----------------------------------------------------------------------


def test_sim_is_braked_until_commanded_and_moves_with_commands() -> None:
    s = sim()
    st = s.step()
    assert all(x.braked for x in st) and all(x.velocity == (0.0, 0.0) for x in st)
    start = np.array(st[0].position)
    for _ in range(3):
        s.command(cmd(0, 0.3))
        st = s.step()
    assert not st[0].braked and st[1].braked
    assert st[0].position[0] > start[0] + 1e-3  # moved along +x (or was blocked, which the scene makes unlikely here)
    assert st[0].velocity[0] > 0


def test_watchdog_brakes_after_n_silent_ticks_and_recovers() -> None:
    s = sim(watchdog=3)
    s.command(cmd(0, 0.3))
    for _ in range(4):  # the command's own step and 3 more without a new one
        st = s.step()
        assert not st[0].braked
        assert s.newly_braked == []
    st = s.step()  # more than 3 steps since the last command: stale
    assert st[0].braked and st[0].velocity == (0.0, 0.0) and s.newly_braked == [0]
    p = st[0].position
    st = s.step()
    assert st[0].position == p and s.newly_braked == []  # held still, reported once
    s.command(cmd(0, -0.3))
    assert not s.step()[0].braked


def test_a_parked_robot_is_held_without_commands_and_the_watchdog_leaves_it_alone() -> None:
    s = sim(watchdog=3)
    s.command(cmd(0, 0.3))
    s.step()
    s.command(protocol.Command(env=0, tick=1, stamp=1.0, accel=(0.3, 0.3), park=True))  # accel ignored
    for _ in range(10):
        st = s.step()
        assert st[0].parked and not st[0].braked and st[0].velocity == (0.0, 0.0)
        assert s.newly_braked == []
    s.command(cmd(0, 0.3))  # the next command moves it again
    st = s.step()
    assert not st[0].parked and st[0].velocity[0] > 0


def test_states_go_out_every_step_and_a_parked_robots_each_rest_period() -> None:
    s = sim(2)
    assert [x.env for x in s.due_states()] == [0, 1]  # everyone at first
    s.command(protocol.Command(env=1, tick=0, stamp=1.0, accel=(0.0, 0.0), park=True))
    heard: dict[int, int] = {0: 0, 1: 0}
    for _ in range(20):
        s.command(cmd(0, 0.3 if s.tick < 10 else -0.3))  # env 0 moves; env 1 rests, parked
        s.step()
        for x in s.due_states():
            heard[x.env] += 1
    assert heard[0] == 20 and heard[1] == 2  # parked at step 1 (a change), then once a rest period (10) later
    assert [x.env for x in s.due_states(everyone=True)] == [0, 1]


def test_sim_rejects_unknown_envs_and_resets() -> None:
    s = sim()
    with pytest.raises(StepError, match="unknown env 5"):
        s.command(cmd(5, 0.0))
    seeds = [x.scene_seed for x in s.states()]
    rep = s.reset(protocol.ResetRequest(seed=10, envs=(1,)))
    assert rep.envs == (1,) and rep.seeds == (11,)
    assert [x.scene_seed for x in s.states()] == [seeds[0], 11]
    info = s.scene_info(1)
    assert info.scene_seed == 11 and len(info.trajectory) == 1
    with pytest.raises(StepError):
        s.reset(protocol.ResetRequest(envs=(9,)))


def test_camera_frames_and_trajectory() -> None:
    s = sim()
    f = s.camera(0)
    assert f.rgb.shape == (WORLD.image_px, WORLD.image_px, 3) and f.height.max() > 0.02
    assert protocol.CameraFrame.decode(f.encode()).env == 0
    for _ in range(4):
        s.step()
    assert s.camera_due()
    assert s.scene_info(0).trajectory.shape == (5, 2)


def test_ticker_keeps_a_fixed_rate_and_resyncs() -> None:
    t = [0.0]
    tk = Ticker(0.1, clock=lambda: t[0])
    assert tk.delay() == 0.0
    t[0] = 0.03
    assert tk.delay() == pytest.approx(0.07)
    t[0] = 1.0  # far behind
    assert tk.delay() < 0 and tk.overruns == 1
    t[0] = 1.0
    assert tk.delay() == pytest.approx(0.1)


# ---- perception ---------------------------------------------------------------------


def test_perception_mask_comes_from_the_height_channel_only() -> None:
    s = sim()
    frame = s.camera(0)
    obs = observe(frame, PerceptionConfig())
    truth = collision_mask(s.world.scenes[0], WORLD.image_px)
    assert obs.collision.dtype == np.uint8 and set(np.unique(obs.collision)) <= {0, 1}
    assert (obs.collision == truth.astype(np.uint8)).mean() > 0.97
    # an obstacle the simulator does not know about, visible only in the height channel
    h = np.array(frame.height)
    h[:10, :10] = 0.1
    seen = observe(frame.replace(height=h), PerceptionConfig())
    assert seen.collision[:10, :10].all()
    assert pixel_map(obs).px == WORLD.image_px and pixel_map(obs).size_m == WORLD.size_m


def test_perception_uses_the_newest_robot_position() -> None:
    core = PerceptionCore(PerceptionConfig())
    s = sim()
    frame = s.camera(0)
    obs = core.on_frame(frame)
    assert obs.robot_xy == frame.robot_xy
    st = protocol.EnvState(
        env=0, tick=frame.tick + 3, stamp=1, position=(0.11, 0.22), velocity=(0, 0), scene_seed=frame.scene_seed
    )
    core.on_state(st)
    assert core.latest(0).robot_xy == (0.11, 0.22)
    old = st.replace(
        tick=0, position=(0.3, 0.3), scene_seed=frame.scene_seed + 1
    )  # another scene: not this frame's robot
    core.on_state(old)
    assert core.latest(0).robot_xy == frame.robot_xy
    assert core.latest(1) is None


# ---- inference ----------------------------------------------------------------------------


class FakePredictor:
    """Counts calls; a constraint for texts with 'slow', a goal mask otherwise; texts naming the bleach are read
    as about it, texts about coffee are refused, the rest carry no reading."""

    px = 16

    def __init__(self, fail: bool = False) -> None:
        self.calls: list[tuple[str, int]] = []
        self.seen: list = []
        self.fail = fail

    def read(self, text: str) -> Intent | None:
        if "coffee" in text:
            return Intent(text, "none", "-", 0.9, 0.9, error="not a correction this system understands")
        if "white jug" in text:  # read right but unsure: asked back
            return Intent(text, "left_of", "-", 0.9, 0.3, "not sure which object it names", ("left_of", "bleach"))
        if "bleach" in text:
            return Intent(text, "left_of", "bleach", 0.9, 0.9)
        return None

    def wording(self, intent: Intent) -> str:
        return f"go {intent.type} the {intent.object}"

    def predict(
        self,
        text: str,
        images: np.ndarray,
        robot_xy: np.ndarray,
        size_m: float = 0.5,
        intent: Intent | None = None,
        object_xy: list | None = None,
    ) -> list[Prediction]:
        self.calls.append((text, len(images)))
        self.seen.append(object_xy)
        if self.fail:
            raise RuntimeError("out of memory")
        out = []
        for _ in images:
            mask = np.ones((16, 16), np.float32) if "slow" in text else np.eye(16, dtype=np.float32)
            kind = "constraint" if "slow" in text else "goal"
            out.append(
                Prediction(
                    position=np.full((16, 16), 0.3, np.float32),
                    velocity=np.full((16, 16), 0.5, np.float32),
                    mask=mask,
                    kind=kind,
                )
            )
        return out


def obs(env: int, tick: int = 1, px: int = 32, objects: tuple[str, ...] = ()) -> protocol.Observation:
    return protocol.Observation(
        env=env,
        tick=tick,
        stamp=1.0,
        scene_seed=env,
        size_m=0.5,
        robot_xy=(0.1, 0.1),
        image=np.zeros((px, px, 3), np.uint8),
        collision=np.zeros((px, px), np.uint8),
        objects=objects,
        object_xy=tuple((0.1 + 0.1 * i, 0.3) for i in range(len(objects))),
    )


def inference(n: int = 3, fail: bool = False) -> tuple[InferenceCore, FakePredictor]:
    fp = FakePredictor(fail)
    core = InferenceCore(fp, InferenceConfig(cost_px=24), clock=lambda: 100.0)
    for e in range(n):
        core.on_observation(obs(e))
    return core, fp


def req(cid: str, text: str, envs: tuple[int, ...] = (), preview: bool = False) -> Pending:
    return Pending(protocol.CorrectRequest(id=cid, text=text, envs=envs, stamp=99.0, preview=preview), received=99.5)


def test_one_model_call_per_text_over_the_union_of_envs() -> None:
    core, fp = inference()
    answers = core.answer([req("a", "go left", (0, 1)), req("b", "go left", (1, 2)), req("c", "go slower", (0,))])
    assert sorted(fp.calls) == [("go left", 3), ("go slower", 1)]
    a, b, c = answers
    assert [x.env for x in a.reply.acks] == [0, 1] and all(x.ok and x.kind == "goal" for x in a.reply.acks)
    assert [lc.env for lc in b.lcosts] == [1, 2] and all(lc.id == "b" for lc in b.lcosts)
    assert c.reply.acks[0].kind == "constraint" and c.lcosts[0].mask.all()
    lc = a.lcosts[0]
    assert lc.position.shape == (24, 24) and lc.mask.dtype == np.uint8
    assert lc.said_stamp == 99.0 and lc.received_stamp == 99.5 and lc.inference_ms == pytest.approx(500.0)
    assert a.reply.batch == 3


def test_a_broadcast_over_many_envs_is_published_part_by_part_as_the_model_reads_it() -> None:
    """Over more than ``stream_envs`` envs the model runs in parts and each part's maps go out at once (so control
    builds goal maps while the model reads the rest); every env is still acked, and nothing is published twice."""
    fp = FakePredictor()
    core = InferenceCore(fp, InferenceConfig(cost_px=24, stream_envs=2), clock=lambda: 100.0)
    for e in range(5):
        core.on_observation(obs(e))
    sent: list[list[int]] = []
    answers = core.answer(
        [req("a", "go left"), req("p", "go left", (0, 1), preview=True), req("c", "go left, then go slower", (3,))],
        publish=lambda msgs: sent.append([m.env for m in msgs if m.id == "a"]),
    )
    assert fp.calls[:3] == [("go left", 2), ("go left", 2), ("go left", 1)]
    assert [envs for envs in sent if envs] == [[0, 1], [2, 3], [4]]
    a, p, c = answers
    assert [x.env for x in a.reply.acks] == [0, 1, 2, 3, 4] and all(x.ok for x in a.reply.acks)
    assert a.lcosts == []  # every map of it went out as its part was read
    assert not p.lcosts and len(p.reply.previews) == 2  # a preview publishes nothing
    assert [(lc.id, lc.after) for lc in c.lcosts] == [("c.1", "c.0")]  # a later part waits for the goal: at the end
    core2, fp2 = inference(5)
    assert len(core2.answer([req("a", "go left")])[0].lcosts) == 5 and fp2.calls == [("go left", 5)]


def test_every_targeted_env_gets_an_ack() -> None:
    core, fp = inference(2)
    core.on_state(protocol.EnvState(env=5, tick=1, stamp=1, position=(0.1, 0.1), velocity=(0, 0)))
    (ans,) = core.answer([req("a", "go left", (0, 99, 5, 0))])
    acks = {a.env: a for a in ans.reply.acks}
    assert list(acks) == [0, 99, 5]  # in order, repeats dropped
    assert acks[0].ok
    assert not acks[99].ok and "unknown env 99" in acks[99].error and "0-1, 5" in acks[99].error
    assert not acks[5].ok and "no observation yet" in acks[5].error
    assert [lc.env for lc in ans.lcosts] == [0]
    assert core.missing([req("x", "go", (0, 5, 99))]) == [5, 99]


def test_bad_text_and_model_failure_become_error_acks() -> None:
    core, fp = inference(2)
    (ans,) = core.answer([req("a", "   ", (0, 1))])
    assert [a.ok for a in ans.reply.acks] == [False, False] and "empty" in ans.reply.acks[0].error and not fp.calls
    core, fp = inference(2, fail=True)
    (ans,) = core.answer([req("a", "go left", ())])  # empty envs: every env with an observation
    assert [a.env for a in ans.reply.acks] == [0, 1]
    assert all("model failed: RuntimeError: out of memory" in a.error for a in ans.reply.acks)
    assert not ans.lcosts


def test_a_correction_about_an_object_applies_only_where_perception_sees_it() -> None:
    core, fp = inference(3)
    core.on_observation(obs(1, tick=2, objects=("bleach", "spam")))
    (ans,) = core.answer([req("a", "go to the left of the bleach", ())])
    acks = {a.env: a for a in ans.reply.acks}
    assert acks[1].ok and acks[1].reading == "left_of bleach"
    for e in (0, 2):
        assert not acks[e].ok and acks[e].error == f"env {e}: no bleach bottle in view"
    assert [lc.env for lc in ans.lcosts] == [1] and fp.calls == [("go to the left of the bleach", 1)]
    assert fp.seen == [[{"bleach": (0.1, 0.3), "spam": (0.2, 0.3)}]]  # where its camera saw them, for "behind X"


def test_a_text_that_is_not_a_correction_is_refused_everywhere_without_a_model_call() -> None:
    core, fp = inference(2)
    (ans,) = core.answer([req("a", "make me a coffee", ())])
    assert [a.ok for a in ans.reply.acks] == [False, False]
    assert all(a.error.startswith("not a correction this system understands") for a in ans.reply.acks)
    assert not ans.lcosts and not fp.calls


def test_an_unsure_reading_is_asked_back_and_a_confirm_applies_exactly_it_grounded_per_env() -> None:
    core, fp = inference(2)
    core.on_observation(obs(0, objects=("bleach",)))
    (ans,) = core.answer([req("q1", "go left of the white jug", (0, 1))])
    assert not ans.lcosts and not fp.calls
    for a in ans.reply.acks:
        assert not a.ok and a.proposal == "go left_of the bleach"
        assert "did you mean: go left_of the bleach? (lc-client confirm q1)" in a.error
    (yes,) = core.answer([Pending(protocol.CorrectRequest(id="c1", text="confirm q1", confirm="q1"), 99.5)])
    assert [(a.env, a.ok) for a in yes.reply.acks] == [(0, True), (1, False)]
    assert yes.reply.acks[1].error == "env 1: no bleach bottle in view"
    assert [lc.env for lc in yes.lcosts] == [0] and yes.lcosts[0].text == "go left_of the bleach"
    assert fp.calls == [("go left_of the bleach", 1)]
    (again,) = core.answer(
        [Pending(protocol.CorrectRequest(id="y1", text="go left of the white jug", envs=(0,), yes=True), 99.5)]
    )
    assert [(a.env, a.ok, a.reading) for a in again.reply.acks] == [(0, True, "left_of bleach")]
    (unknown,) = core.answer([Pending(protocol.CorrectRequest(id="c2", text="confirm nope", confirm="nope"), 99.5)])
    assert all(not a.ok and "no question 'nope' to confirm" in a.error for a in unknown.reply.acks)
    (sure,) = core.answer([req("n1", "make me a coffee", ())])
    assert all(a.proposal == "" and "did you mean" not in a.error for a in sure.reply.acks)


def test_a_proposal_is_made_only_for_a_known_object_read_unsure() -> None:
    from langcost.language.grammar import REFERENTS, UNKNOWN_OBJECT
    from langcost.language.intent import IntentThresholds, proposal

    th = IntentThresholds()

    def probs(**p: float) -> np.ndarray:
        out = np.zeros(len(REFERENTS), np.float32)
        for k, v in p.items():
            out[REFERENTS.index(UNKNOWN_OBJECT if k == "unknown" else k)] = v
        return out

    assert proposal("left_of", 0.9, probs(bleach=0.4, mustard=0.3), th) == ("left_of", "bleach")
    assert proposal("left_of", 0.9, probs(bleach=0.3, unknown=0.5), th) is None  # a thing it does not know
    assert proposal("left_of", 0.9, probs(bleach=0.1, mustard=0.1), th) is None  # no object it is sure enough of
    assert proposal("none", 0.4, probs(bleach=0.5), th) is None  # not a correction
    assert proposal("slower", 0.3, probs(), th) == ("slower", "-")
    assert proposal("slower", 0.1, probs(), th) is None


def test_preview_returns_maps_and_publishes_nothing() -> None:
    core, _ = inference(2)
    (ans,) = core.answer([req("a", "go left", (0,), preview=True)])
    assert not ans.lcosts and len(ans.reply.previews) == 1
    pv = ans.reply.previews[0]
    assert pv.position.shape == (16, 16) and pv.image.shape == (32, 32, 3)


def test_inference_uses_the_freshest_robot_position() -> None:
    core, _ = inference(1)
    core.on_state(protocol.EnvState(env=0, tick=5, stamp=1, position=(0.4, 0.3), velocity=(0, 0), scene_seed=0))
    assert core.robot_xy(0) == (0.4, 0.3)
    core.on_observation(obs(0, tick=9))
    assert core.robot_xy(0) == (0.1, 0.1)


def test_fmt_envs() -> None:
    assert fmt_envs([3, 0, 1, 2, 7, 9, 10]) == "0-3, 7, 9-10"
    assert fmt_envs([]) == "none"


# ---- control ------------------------------------------------------------------------------


def test_a_compound_text_is_answered_part_by_part_and_later_parts_wait_for_the_goal_before_them() -> None:
    core, fp = inference(2)
    core.on_observation(obs(0, objects=("bleach",)))
    [ans] = core.answer([req("c1", "go to the left of the bleach, then go slower", (0, 1))])
    acks = ans.reply.acks
    assert [(a.env, a.part, a.id) for a in acks] == [(0, 0, "c1.0"), (1, 0, "c1.0"), (0, 1, "c1.1"), (1, 1, "c1.1")]
    assert acks[0].ok and acks[0].kind == "goal" and acks[0].part_text == "go to the left of the bleach"
    assert not acks[1].ok and "no bleach bottle in view" in (acks[1].error or "")  # refused alone
    assert acks[2].ok and acks[2].waits_for == "c1.0" and acks[2].part_text == "go slower"
    assert acks[3].ok and acks[3].waits_for is None  # env 1 has no goal part to wait for
    assert [(lc.env, lc.id, lc.after) for lc in ans.lcosts] == [
        (0, "c1.0", None),
        (0, "c1.1", "c1.0"),
        (1, "c1.1", None),
    ]
    assert ans.reply.id == "c1" and sorted(fp.calls) == [("go slower", 2), ("go to the left of the bleach", 1)]
    [one] = core.answer([req("c2", "go up, then make me a coffee", (0,))])
    assert [(a.part, a.ok) for a in one.reply.acks] == [(0, True), (1, False)]
    assert "not a correction" in (one.reply.acks[1].error or "")
    [single] = core.answer([req("c3", "go slower", (0,))])
    assert [(a.id, a.part, a.part_text, a.waits_for) for a in single.reply.acks] == [("c3", 0, "go slower", None)]


def control(envs: list[int] | None = None) -> ControlCore:
    t = [1000.0]
    core = ControlCore(
        envs or [0, 1],
        ControlConfig(map_px=32, status_every=3, map_workers=0),
        PlannerConfig(particles=32, horizon=8, knots=4),
        WORLD,
        Algorithm1Config(),
        clock=lambda: t[0],
    )
    core._t = t  # type: ignore[attr-defined]
    return core


def state(env: int, tick: int = 1, xy: tuple[float, float] = (0.1, 0.1), seed: int = 0) -> protocol.EnvState:
    return protocol.EnvState(env=env, tick=tick, stamp=1.0, position=xy, velocity=(0.05, 0.0), scene_seed=seed)


def lcost(env: int, cid: str, kind: str, px: int = 16) -> protocol.LanguageCostMsg:
    mask = np.ones((px, px), np.uint8) if kind == "constraint" else np.eye(px, dtype=np.uint8)
    return protocol.LanguageCostMsg(
        env=env,
        id=cid,
        text=f"text {cid}",
        kind=kind,
        position=np.full((px, px), 0.2, np.float32),
        velocity=np.full((px, px), 0.5, np.float32),
        mask=mask,
        said_stamp=990.0,
        received_stamp=990.1,
        published_stamp=990.2,
        inference_ms=30.0,
    )


def test_lcost_applied_once_per_id_and_constraints_stack() -> None:
    core = control()
    for e in (0, 1):
        core.on_state(state(e))
    assert core.on_lcost(lcost(0, "d1", "goal"), received=999.0) == ("goal", True)
    assert core.on_lcost(lcost(0, "d1", "goal")) == ("goal", False)  # repeat: no-op
    assert core.on_lcost(lcost(0, "c1", "constraint"))[0] == "constraint"
    assert core.on_lcost(lcost(0, "c2", "constraint"))[0] == "constraint"
    st = core.status(0)
    assert st.mode == "language_goal"
    assert st.active == ("d1", "c1", "c2")
    assert [c.id for c in st.corrections] == ["d1", "c1", "c2"]
    assert len(core.ctrl.corrections[0].constraints) == 2
    d1 = st.correction("d1")
    assert d1 is not None and d1.said_stamp == 990.0 and d1.received_stamp == 999.0 and d1.applied_stamp == 1000.0
    assert core.status(1).active == () and core.status(1).mode == "idle"
    assert core.changed == {0, 1} or core.changed == {0}


def test_a_goal_correction_is_pending_while_its_maps_are_built_and_commands_keep_flowing() -> None:
    """With a map worker, control answers every state while a goal map is built; the status says ``pending``
    (not applied) until the planner acts on it, and ``applied_stamp`` is when that happened. (A thread worker,
    so the test can hold the build; tests/planner covers the process workers.)"""
    t = [1000.0]
    core = ControlCore(
        [0, 1],
        ControlConfig(map_px=32, map_workers=1, map_processes=False),
        PlannerConfig(particles=32, horizon=8, knots=4),
        WORLD,
        Algorithm1Config(),
        clock=lambda: t[0],
    )
    for e in (0, 1):
        core.on_observation(obs(e))
    release = threading.Event()
    real = goal_maps_mod.goal_map
    goal_maps_mod.goal_map = lambda *a: (release.wait(5.0), real(*a))[1]  # type: ignore[assignment]
    try:
        for e in (0, 1):
            core.on_state(state(e, seed=e))
        core.on_lcost(lcost(0, "d1", "goal"))
        c = core.status(0).correction("d1")
        assert c is not None and c.state == "pending" and c.applied_stamp == 0.0 and core.status(0).active == ()
        for tick in range(2, 5):  # every env keeps getting a command each tick
            t[0] += 0.1
            for e in (0, 1):
                core.on_state(state(e, tick=tick, seed=e))
            assert [cmd.env for cmd in core.step()] == [0, 1]
        assert core.status(0).correction("d1").state == "pending"  # type: ignore[union-attr]
        release.set()
        t[0] += 0.05
        deadline = time.monotonic() + 10
        while core.status(0).correction("d1").state == "pending" and time.monotonic() < deadline:  # type: ignore
            core.install_ready()
            time.sleep(0.01)
    finally:
        goal_maps_mod.goal_map = real  # type: ignore[assignment]
    c = core.status(0).correction("d1")
    assert c is not None and c.state == "active" and c.applied_stamp == pytest.approx(1000.35)
    assert core.status(0).active == ("d1",) and 0 in core.changed


def test_a_new_directive_replaces_the_old_one_in_the_status() -> None:
    core = control()
    core.on_state(state(0))
    core.on_lcost(lcost(0, "d1", "goal"))
    core.on_lcost(lcost(0, "d2", "goal"))
    st = core.status(0)
    assert st.active == ("d2",) and [c.state for c in st.corrections] == ["replaced", "active"]


def test_goal_clear_and_distance() -> None:
    core = control()
    core.on_state(state(0, xy=(0.1, 0.1)))
    core.set_goal(0, (0.4, 0.5))
    st = core.status(0)
    assert st.mode == "task" and st.goal == (0.4, 0.5) and st.distance_to_goal == pytest.approx(0.5) and not st.reached
    core.set_goal(0, (0.1, 0.102))
    assert core.status(0).reached
    with pytest.raises(StepError, match="outside the workspace"):
        core.set_goal(0, (2.0, 0.1))
    core.on_lcost(lcost(0, "c1", "constraint"))
    assert core.clear(()) == [0, 1]
    assert core.status(0).active == () and core.status(0).corrections[0].state == "cleared"
    with pytest.raises(StepError, match="unknown env 7"):
        core.clear((7,))


def test_remove_undoes_per_env_and_reports_what_still_acts() -> None:
    core = control()
    core.on_state(state(0))
    core.on_lcost(lcost(0, "c1", "constraint"))
    core.on_lcost(lcost(0, "d1", "goal"))
    core.changed.clear()
    undo = core.remove(())
    assert [(r.env, r.removed, r.active) for r in undo] == [(0, "d1", ("c1",)), (1, None, ())]
    assert core.changed == {0}
    st = core.status(0)
    assert st.active == ("c1",) and [c.state for c in st.corrections] == ["active", "removed"] and st.mode == "idle"
    named = core.remove((0,), "zzz")
    assert named[0].removed is None and named[0].active == ("c1",)  # an unknown id names what acts
    assert core.remove((0,), "c1")[0].removed == "c1" and core.status(0).active == ()
    with pytest.raises(StepError, match="unknown env 7"):
        core.remove((7,))


def test_a_part_after_a_goal_waits_until_the_goal_is_done() -> None:
    core = control()
    core.on_state(state(0))
    core.set_goal(0, (0.4, 0.4))
    core.on_lcost(lcost(0, "s.0", "goal"))
    kind, new = core.on_lcost(lcost(0, "s.1", "constraint").replace(after="s.0"))
    assert new and kind == "constraint"
    assert core.on_lcost(lcost(0, "s.1", "constraint").replace(after="s.0")) == ("constraint", False)  # once
    st = core.status(0)
    assert st.active == ("s.0",) and [(c.id, c.state) for c in st.corrections] == [
        ("s.0", "active"),
        ("s.1", "waiting"),
    ]
    assert core.ctrl.corrections[0].constraints == []
    core.ctrl.corrections[0].update(0.0)  # the robot reaches the directive: Algorithm 1 hands back to the task
    assert core.release(0) == ["s.1"]
    st = core.status(0)
    assert st.active == ("s.1",) and st.correction("s.0").state == "done"
    core.on_lcost(lcost(0, "t.0", "goal"))
    core.on_lcost(lcost(0, "t.1", "goal").replace(after="t.0"))
    core.on_lcost(lcost(0, "t.2", "constraint").replace(after="t.1"))  # waits for a goal that itself waits
    assert [w.id for w, _ in core.waiting[0]] == ["t.1", "t.2"]
    core.remove((0,), "t.0")  # taking the goal away releases what waited for it, in order
    assert core.status(0).active == ("s.1", "t.1") and [w.id for w, _ in core.waiting[0]] == ["t.2"]
    core.clear((0,))
    assert core.waiting[0] == [] and core.status(0).active == ()


def test_a_kept_constraint_survives_a_reset_and_is_grounded_again_in_the_new_scene() -> None:
    core = control()
    core.on_state(state(0, seed=0))
    core.on_lcost(lcost(0, "k1", "constraint").replace(keep=True))
    core.on_lcost(lcost(0, "c2", "constraint"))  # not kept: a reset drops it as before
    assert core.status(0).correction("k1").kept
    core.on_state(state(0, seed=5))  # a reset: a new scene
    st = core.status(0)
    assert st.active == () and st.correction("c2").state == "cleared"
    k1 = st.correction("k1")
    assert k1.state == "held" and k1.kept and "new scene" in k1.note
    assert core.due_regrounds() == []  # not until the new scene has been seen
    core.on_observation(obs(0, px=32).replace(scene_seed=5))
    [(env, kid, new, text)] = core.due_regrounds()
    assert (env, kid, text) == (0, "k1", "text k1") and new != "k1"
    core.on_reground(0, "k1", new, False, "env 0: no mustard bottle in view")
    held = core.status(0).correction("k1")
    assert held.state == "held" and held.note == "env 0: no mustard bottle in view"
    core.on_state(state(0, seed=6))  # the next scene tries again
    core.on_observation(obs(0, px=32).replace(scene_seed=6))
    [(_, _, new2, _)] = core.due_regrounds()
    core.on_lcost(lcost(0, new2, "constraint").replace(keep=True, text="text k1"))  # inference grounded it
    st = core.status(0)
    assert st.active == (new2,) and st.correction(new2).kept and st.correction("k1").state == "cleared"
    assert core.remove((0,), new2)[0].removed == new2 and core.kept[0] == {}  # removed: not kept any more
    core.on_lcost(lcost(0, "k3", "constraint").replace(keep=True))
    core.clear((0,))
    assert core.kept[0] == {}  # an explicit clear drops kept constraints too


def test_keep_marks_constraint_maps_only_and_a_standing_order_asks_for_it() -> None:
    core, _ = inference(1)
    [a] = core.answer([req("k", "from now on, go slower", (0,))])
    assert a.lcosts[0].keep and a.reply.acks[0].part_text == "go slower"
    [b] = core.answer([req("g", "from now on, go left", (0,))])
    assert not b.lcosts[0].keep  # a goal ends when reached: nothing to keep
    [c] = core.answer([Pending(req("c", "go slower", (0,)).request.replace(keep=True), received=99.5)])
    assert c.lcosts[0].keep


def test_step_waits_for_the_envs_it_plans_and_parks_the_idle_ones_at_rest() -> None:
    core = control()
    assert not core.due()
    core.on_state(state(0, tick=4), now=1000.0)
    assert core.due(now=1000.01)  # nothing to plan for: an idle env's state is answered at once
    [cmd] = core.step()
    # no collision mask yet: the command cancels the velocity instead of planning
    assert cmd.env == 0 and cmd.tick == 4 and cmd.accel == pytest.approx((-0.3, 0.0)) and not cmd.park
    for e in (0, 1):
        core.on_observation(obs(e, px=64).replace(scene_seed=0))
        core.set_goal(e, (0.4, 0.4))
    core.on_state(state(0, tick=5), now=1000.0)
    assert not core.due(now=1000.01)  # env 1 has somewhere to go: its state is waited for
    assert core.due(now=1000.0 + 0.6 * WORLD.dt)  # step timeout with a partial set
    core.on_state(state(1, tick=5), now=1000.0)
    assert core.due()
    cmds = core.step()
    assert [c.env for c in cmds] == [0, 1] and all(c.accel != pytest.approx((-0.3, 0.0)) for c in cmds)  # planned
    assert core.planned.all()
    core.set_goal(1, None)  # nothing to go to: braked, then parked once at rest, then left alone
    core.on_state(state(0, tick=6))
    core.on_state(state(1, tick=6))
    cmds = {c.env: c for c in core.step()}
    assert cmds[1].accel == pytest.approx((-0.3, 0.0)) and not cmds[1].park and core.planned.tolist() == [True, False]
    core.on_state(state(0, tick=7))
    core.on_state(state(1, tick=7).replace(velocity=(0.0, 0.0)))
    cmds = {c.env: c for c in core.step()}
    assert cmds[1].park and not cmds[0].park
    core.on_state(state(1, tick=17).replace(velocity=(0.0, 0.0), parked=True))  # the sim holds it: no command
    core.on_state(state(0, tick=17))
    assert [c.env for c in core.step()] == [0]
    core.set_goal(1, (0.2, 0.3))  # somewhere to go again: its exact, held state is answered at the next step
    assert not core.due()  # which waits for env 0's (moving) state only
    core.on_state(state(0, tick=18))
    assert core.due()
    assert [c.env for c in core.step()] == [0, 1]
    assert core.status(0).observed and core.status(1).observed


def test_a_parked_robots_state_does_not_start_a_planning_step_of_the_driven_ones() -> None:
    core = control()
    for e in (0, 1):
        core.on_observation(obs(e, px=64).replace(scene_seed=0))
    core.set_goal(0, (0.4, 0.4))
    core.on_state(state(0, tick=1))
    core.on_state(state(1, tick=1).replace(velocity=(0.0, 0.0), parked=True))
    assert core.due()
    core.step()
    core.on_state(state(1, tick=11).replace(velocity=(0.0, 0.0), parked=True), now=1000.0)  # its rest period
    assert not core.due(now=1000.0) and not core.due(now=1000.0 + 2 * WORLD.dt)  # waits for env 0's state
    core.on_state(state(0, tick=12), now=1000.2)
    assert core.due(now=1000.2)
    assert [c.env for c in core.step()] == [0]  # env 1 is parked: nothing to send it


def test_a_robot_settled_at_its_goal_is_not_planned_until_its_goal_or_corrections_change() -> None:
    core = control([0])
    core.on_observation(obs(0, px=64).replace(scene_seed=0))
    core.set_goal(0, (0.3, 0.3))
    core.on_state(state(0, tick=1, xy=(0.3, 0.3)).replace(velocity=(0.0, 0.0)))
    core.step()
    assert core.planned.tolist() == [True] and core.to_plan().tolist() == [False]  # at its goal, at rest
    core.on_state(state(0, tick=2, xy=(0.3, 0.3)).replace(velocity=(0.0, 0.0)))
    [park] = core.step()
    assert park.park
    core.on_lcost(lcost(0, "c1", "constraint"))  # a new correction: planned again
    assert core.to_plan().tolist() == [True]


def test_a_new_scene_drops_old_corrections_and_mask() -> None:
    core = control()
    core.on_state(state(0, seed=0))
    core.on_observation(obs(0).replace(scene_seed=0))
    core.on_lcost(lcost(0, "c1", "constraint"))
    core.on_state(state(0, seed=42))
    st = core.status(0)
    assert st.active == () and not st.observed
    assert not core.on_observation(obs(0).replace(scene_seed=0))  # a frame of the old scene
    assert core.on_observation(obs(0).replace(scene_seed=42))


def test_status_cadence_and_costmaps() -> None:
    core = control()
    core.on_lcost(lcost(0, "c0", "constraint"))
    assert core.status_due() == [0, 1]  # every env's status at first
    core.on_lcost(lcost(0, "c1", "constraint"))
    assert core.status_due() == [0]  # then the changed ones
    assert core.status_due() == []
    core._t[0] += 3.01 * WORLD.dt  # type: ignore[attr-defined]
    assert core.status_due() == [0, 1]  # and every env each status_every periods
    core.on_lcost(lcost(1, "d1", "goal"))
    maps = core.costmaps(1)
    assert maps.goal.shape == (32, 32) and maps.goal.max() > 0 and maps.constraint.max() == 0
    assert core.costmaps(0).goal.max() == 0
    with pytest.raises(StepError):
        core.costmaps(3)
