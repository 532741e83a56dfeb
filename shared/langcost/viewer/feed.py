"""What the viewer reads from the stack: one zenoh client session, the newest message of each env's streams,
and the pictures a page asks for.

The viewer is one more client of the stack: it subscribes to the ``state``, ``camera`` and ``status`` keys
(each callback only keeps the newest payload; decoding and drawing wait until a page wants the tile), asks
perception for the picture of a scene it has no camera frame of (frames go out when a scene is set, which may
be before the viewer started), the simulator for the trajectory so far and control for the cost maps, and
says corrections through :class:`~langcost.stack.clientlib.Client`, as ``lc-client`` does. Nothing here is the
stack's state: every cache can be dropped and fetched again. A query that fails leaves a note on the tile ("no
answer from the simulator") and is tried again later; no router yet means every API call answers 503 until one
appears.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
import zlib
from dataclasses import dataclass
from typing import Any

import numpy as np

from langcost.config.stack import ViewerConfig, ZenohConfig
from langcost.stack import protocol
from langcost.stack.clientlib import Client, StackError
from langcost.stack.session import NoRouterError, QueryFailed, open_session, query, where
from langcost.viewer import frames

log = logging.getLogger("langcost.viewer")

STREAMS = {"state": protocol.EnvState, "camera": protocol.CameraFrame, "status": protocol.Status}
STALE_S = 3.0  # a stream silent this long is named on the tile
RETRY_S = 2.0  # a failed scene or cost map query is asked again after this long
TRACK_GAP_S = 2.0  # a trajectory not extended for this long is fetched again from the simulator
TRAJECTORY_MAX = 4000


@dataclass
class Track:
    """One env's trajectory so far: the simulator's record, extended with the states seen since."""

    seed: int
    tick: int
    points: list[tuple[float, float]]
    fetched: float  # monotonic time of the simulator's answer (or of its failure)
    extended: float  # monotonic time of the last state added
    note: str = ""


@dataclass
class Latest:
    """The newest payload of one stream of one env, and when it came."""

    raw: bytes
    at: float
    decoded: Any = None
    picture: int = 0  # camera frames: a checksum of the image, so a frame that looks the same is not sent again


@dataclass
class Sent:
    """What one page was last sent of one env, so only what changed goes again."""

    frame: Any = None
    status: Any = None
    overlays: Any = None
    detail: Any = None
    detail_at: float = 0.0


class Feed:
    """The viewer's one zenoh session and its view of every env (thread-safe; the pages share it)."""

    def __init__(self, cfg: ViewerConfig, zc: ZenohConfig) -> None:
        self.cfg = cfg
        self.zc = zc
        self.error = f"no langcost router at {where(zc)} yet (the viewer keeps trying)"
        self.live: list[int] = []
        self._session: Any = None
        self._subs: list[Any] = []
        self._token: Any = None
        self._announce = False
        self._lock = threading.Lock()
        self._latest: dict[str, dict[int, Latest]] = {k: {} for k in STREAMS}
        self._tracks: dict[int, Track] = {}
        self._views: dict[int, tuple[protocol.Observation | None, float]] = {}  # perception's picture, when asked
        self._maps: dict[int, tuple[Any, protocol.CostMaps | None, float]] = {}
        self._renders: dict[tuple[str, int], tuple[Any, Any]] = {}
        self._work = threading.Lock()  # one update at a time: tracks and cost maps are shared by the pages
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # ---- the session ------------------------------------------------------------------------------
    def start(self) -> None:
        """Connect (retrying until a router answers) and keep the list of live envs fresh, in the background."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="viewer-feed", daemon=True)
            self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            if self._session is None:
                self._connect()
            if self._session is not None:
                try:
                    self.live = live = Client(self._session).envs()
                    self.error = "" if live else self._why_no_envs()
                except Exception as e:  # the router went away mid-query: keep the session, zenoh reconnects
                    self.error = f"liveliness query failed: {e}"
            self._stop.wait(1.0)

    def _why_no_envs(self) -> str:
        if not Client(self._session).alive("router"):
            return f"the router at {where(self.zc)} is not answering (the viewer reconnects when it is back)"
        return "no live envs (is the simulator running?)"

    def _connect(self) -> None:
        try:
            sess = open_session(self.zc)
        except NoRouterError as e:
            self.error = f"{e} (the viewer keeps trying)"
            return
        except Exception as e:
            self.error = f"could not open a zenoh session: {e}"
            return
        try:
            for name in STREAMS:
                self._subs.append(sess.declare_subscriber(protocol.pattern(name), self._keeper(name)))
        except Exception as e:
            self.error = f"could not subscribe: {e}"
            for sub in self._subs:
                with contextlib.suppress(Exception):
                    sub.undeclare()
            self._subs.clear()
            with contextlib.suppress(Exception):
                sess.close()
            return
        with self._lock:
            self._session = sess
            if self._announce:
                self._declare_token()
        log.info("connected to %s", where(self.zc))

    def _keeper(self, name: str) -> Any:
        def keep(sample: Any) -> None:  # zenoh's thread: no decoding here, only the newest bytes
            try:
                env = protocol.env_of(name, str(sample.key_expr))
            except protocol.ProtocolError:
                return
            self._latest[name][env] = Latest(sample.payload.to_bytes(), time.monotonic())

        return keep

    def announce(self) -> None:
        """Declare ``lc/alive/viewer/{instance}`` (once the page is served), now or when the session opens."""
        with self._lock:
            self._announce = True
            if self._session is not None:
                self._declare_token()

    def _declare_token(self) -> None:
        if self._token is None:
            self._token = self._session.liveliness().declare_token(
                protocol.key("alive", entity="viewer", instance=self.cfg.instance)
            )

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5)
        with self._lock:
            for s in self._subs:
                with contextlib.suppress(Exception):
                    s.undeclare()
            self._subs.clear()
            if self._token is not None:
                with contextlib.suppress(Exception):
                    self._token.undeclare()
                self._token = None
            if self._session is not None:
                with contextlib.suppress(Exception):
                    self._session.close()
            self._session = None

    @property
    def connected(self) -> bool:
        return self._session is not None

    def client(self) -> Client:
        """The client library over this session; StackError (503) while no router has answered."""
        if self._session is None:
            raise StackError(self.error)
        return Client(self._session)

    # ---- decoded streams -----------------------------------------------------------------------------
    def _get(self, name: str, env: int) -> tuple[Any, float, int]:
        """The newest decoded message of a stream, its age in seconds and its picture checksum
        (None, inf, 0 when none came)."""
        got = self._latest[name].get(env)
        if got is None:
            return None, float("inf"), 0
        if got.decoded is None:
            try:
                got.decoded = STREAMS[name].decode(got.raw)
                if name == "camera":
                    got.picture = zlib.crc32(np.ascontiguousarray(got.decoded.rgb).data)
            except protocol.ProtocolError as e:
                log.warning("env %d: bad %s: %s", env, name, e)
                return None, float("inf"), 0
        return got.decoded, time.monotonic() - got.at, got.picture

    def _track(self, env: int, st: protocol.EnvState | None) -> Track | None:
        """The trajectory so far; fetched from the simulator when new, after a reset or a gap."""
        if st is None:
            return self._tracks.get(env)
        now = time.monotonic()
        tr = self._tracks.get(env)
        fresh = (
            tr is not None
            and tr.seed == st.scene_seed
            and tr.tick <= st.tick  # a reset starts the ticks again
            and now - tr.extended < TRACK_GAP_S
            and not (tr.note and now - tr.fetched > RETRY_S)  # the simulator did not answer: ask again later
        )
        if not fresh:
            tr = Track(st.scene_seed, st.tick, [], now, now)
            try:
                info = self.client().scene(env, timeout=self.cfg.query_timeout_s)
                tr.points = [tuple(p) for p in np.asarray(info.trajectory, np.float64).tolist()]
            except (StackError, QueryFailed, protocol.ProtocolError) as e:
                tr.note = f"no answer from the simulator ({e})"[:120]
            except Exception as e:  # a zenoh error while the router restarts
                tr.note = f"no answer from the simulator ({type(e).__name__})"
            self._tracks[env] = tr
        last = tr.points[-1] if tr.points else None
        pos = (float(st.position[0]), float(st.position[1]))
        if last is None or abs(last[0] - pos[0]) + abs(last[1] - pos[1]) > 5e-4:
            tr.points.append(pos)
            del tr.points[:-TRAJECTORY_MAX]
        tr.tick, tr.extended = st.tick, now
        return tr

    def _picture(self, env: int, st: protocol.EnvState | None) -> tuple[Any, float, int, int] | None:
        """(rgb, size_m, scene seed, checksum) of the env's scene: the newest camera frame, or, where none shows
        the scene the robot is in, perception's observation of it (asked again after RETRY_S if it had none)."""
        cam, _, picture = self._get("camera", env)
        if cam is not None and (st is None or cam.scene_seed == st.scene_seed):
            return cam.rgb, cam.size_m, cam.scene_seed, picture
        view, asked = self._views.get(env, (None, -float("inf")))
        want = st.scene_seed if st is not None else None
        if (view is None or view.scene_seed != want) and time.monotonic() - asked > RETRY_S:
            view = None
            try:
                got = query(
                    self.client().s,
                    protocol.key("latest", env=env),
                    None,
                    protocol.Observation,
                    timeout=self.cfg.query_timeout_s,
                )
                view = got[0] if got else None
            except Exception as e:  # perception down or no observation yet: the tile waits, asked again later
                log.info("env %d: no picture from perception: %s", env, e)
            self._views[env] = (view, time.monotonic())
        if view is None:
            return None if cam is None else (cam.rgb, cam.size_m, cam.scene_seed, picture)
        return view.image, view.size_m, view.scene_seed, zlib.crc32(np.ascontiguousarray(view.image).data)

    def _costmaps(self, env: int, status: protocol.Status | None) -> tuple[Any, protocol.CostMaps | None, str]:
        """Control's cost maps, asked again only when the env's corrections change (or after a failure)."""
        if status is None:
            return None, None, ""
        key = (status.mode, tuple((c.id, c.state) for c in status.corrections))
        now = time.monotonic()
        got = self._maps.get(env)
        if got is not None and got[0] == key and (got[1] is not None or now - got[2] < RETRY_S):
            return key, got[1], "" if got[1] is not None else "no answer from control for its cost maps"
        maps = None
        try:
            maps = self.client().costmaps(env, timeout=self.cfg.query_timeout_s)
        except Exception as e:  # costmaps() itself returns None on a failed query; a zenoh error lands here
            log.info("env %d: cost maps: %s", env, e)
        self._maps[env] = (key, maps, now)
        return key, maps, "" if maps is not None else "no answer from control for its cost maps"

    def _render(self, kind: str, env: int, sig: Any, draw: Any) -> Any:
        """Draw once per picture: pages looking at the same env share it."""
        with self._lock:
            got = self._renders.get((kind, env))
        if got is not None and got[0] == sig:
            return got[1]
        out = draw()
        with self._lock:
            self._renders[(kind, env)] = (sig, out)
        return out

    # ---- what a page is sent ---------------------------------------------------------------------------
    def updates(self, envs: list[int], sent: dict[int, Sent], detail: int | None) -> list[dict[str, Any]]:
        """One page's changed tiles (``sent`` is what that page was sent, updated in place)."""
        out = []
        with self._work:
            for e in envs:
                m = self.update(e, sent.setdefault(e, Sent()), detail == e)
                if m is not None:
                    out.append(m)
        return out

    def update(self, env: int, sent: Sent, detail: bool = False) -> dict[str, Any] | None:
        """The parts of env's tile that changed since ``sent`` (updated in place); None when nothing did."""
        st, st_age, _ = self._get("state", env)
        pic = self._picture(env, st)
        status, status_age, _ = self._get("status", env)
        track = self._track(env, st)
        notes = []
        if st is None or st_age > STALE_S:
            notes.append("no state from the simulator" + ("" if st is None else f" for {st_age:.0f} s"))
        if status is None or status_age > STALE_S:
            notes.append("no status from control" + ("" if status is None else f" for {status_age:.0f} s"))
        if track is not None and track.note:
            notes.append(track.note)
        key, maps, maps_note = self._costmaps(env, status if status_age <= STALE_S else None)
        if maps_note:
            notes.append(maps_note)
        msg: dict[str, Any] = {"t": "tile", "env": env}

        size_m = pic[1] if pic is not None else (maps.size_m if maps is not None else 1.0)
        robot = tuple(st.position) if st is not None else None
        scale = frames.TILE_PX / size_m
        frame_sig = (
            None if pic is None else (pic[2], pic[3]),
            None if robot is None else (round(robot[0] * scale), round(robot[1] * scale)),
            0 if track is None else len(track.points),
        )
        if frame_sig != sent.frame:
            sent.frame = frame_sig

            def draw() -> str:
                if pic is None:
                    img = frames.blank_tile("waiting for a camera frame")
                else:
                    traj = np.asarray(track.points if track else [], np.float64).reshape(-1, 2)
                    img = frames.tile_image(np.asarray(pic[0]), pic[1], traj, robot)
                return frames.data_url(frames.jpeg(img), "image/jpeg")

            msg["frame"] = self._render("frame", env, frame_sig, draw)
        fields = frames.status_fields(status)
        fields["goal"] = frames.goal_percent(status.goal if status is not None else None, size_m)
        fields["seed"] = st.scene_seed if st is not None else None
        fields["notes"] = notes
        if fields != sent.status:
            sent.status = fields
            msg["status"] = fields
        overlay_sig = (key, maps is not None)
        if overlay_sig != sent.overlays:
            sent.overlays = overlay_sig
            msg["overlays"] = self._render("overlays", env, overlay_sig, lambda: frames.overlays(maps))
        if detail:
            detail_sig = (overlay_sig, fields["seed"])
            now = time.monotonic()
            if detail_sig != sent.detail or now - sent.detail_at > 2.0:
                sent.detail, sent.detail_at = detail_sig, now
                msg["detail"] = self.detail(env, status, maps)
        return msg if len(msg) > 2 else None

    def detail(self, env: int, status: protocol.Status | None, maps: protocol.CostMaps | None) -> dict[str, Any]:
        """The opened tile's maps beside it (directive cost, constraints, collision mask), as snapshots draw them."""
        from langcost import drawing
        from langcost.stack.snapshots import snapshot_panels

        try:
            info = self.client().scene(env, timeout=self.cfg.query_timeout_s)
        except Exception as e:
            return {"image": None, "note": f"no answer from the simulator ({e})"[:200]}
        panels = snapshot_panels(info, status, maps)[1:]
        return {"image": frames.data_url(frames.png(drawing.grid(panels, len(panels))), "image/png"), "note": ""}
