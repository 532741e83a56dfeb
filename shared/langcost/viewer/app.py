"""The viewer's ASGI application: the page, the JSON API (the CLI's semantics) and the tile stream.

``GET /`` the page; ``GET /api/envs``, ``GET /api/status``, ``POST /api/say`` (answers what
``lc-client say --json`` prints: :meth:`SayResult.as_dict`), ``POST /api/confirm`` (yes to a say's "did you
mean ...?": ``lc-client confirm``), ``POST /api/goal``, ``POST /api/clear``,
``POST /api/reset``; ``/ws`` streams each watched tile's changed parts (a keepalive when nothing changed).
Bad input gets a 4xx naming the field (a service refusing a value, e.g. a goal off the table, is a 422 too);
a stack that is not there gets 503 and a query nobody answered 504, and the server keeps serving.
"""

from __future__ import annotations

import contextlib
import json
import logging
import time
from collections.abc import AsyncIterator, Callable
from typing import Any

import anyio
from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

from langcost.config.stack import ViewerConfig
from langcost.stack import protocol
from langcost.stack.clientlib import SayResult, StackError
from langcost.stack.session import QueryFailed
from langcost.viewer import frames
from langcost.viewer.feed import Feed, Sent
from langcost.viewer.requests import (
    BadRequest,
    parse_confirm,
    parse_env_query,
    parse_envs_only,
    parse_goal,
    parse_reset,
    parse_say,
)

log = logging.getLogger("langcost.viewer")

MAX_BODY_BYTES = 64 * 1024
KEEPALIVE_S = 2.0  # a stream with nothing new sends {"t": "keepalive"} this often
STATIC = ("langcost.viewer", "static")


def error(status: int, message: str, field: str = "") -> JSONResponse:
    return JSONResponse({"error": message, "field": field}, status_code=status)


async def json_body(request: Request) -> Any:
    raw = await request.body()
    if len(raw) > MAX_BODY_BYTES:
        raise BadRequest("", f"the body is {len(raw)} bytes, at most {MAX_BODY_BYTES}", 413)
    if not raw.strip():
        return None
    try:
        return json.loads(raw)
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise BadRequest("", f"the body is not JSON: {e}", 400) from None


def say_answer(res: SayResult) -> dict[str, Any]:
    """``lc-client say --json``'s object; with a preview, each env's C, M and C*M picture beside it."""
    out = res.as_dict()
    if res.reply is not None and res.reply.previews:
        from langcost.stack.snapshots import preview_image

        kinds = {a.env: a.kind or "?" for a in res.acks}
        out["previews"] = [
            {
                "env": pv.env,
                "kind": kinds.get(pv.env, "?"),
                "image": frames.data_url(frames.png(preview_image(pv, res.text, kinds.get(pv.env, "?"))), "image/png"),
            }
            for pv in res.reply.previews
        ]
    return out


class Viewer:
    """The endpoints over one :class:`Feed`; every blocking zenoh call runs in a worker thread."""

    def __init__(self, feed: Feed, cfg: ViewerConfig) -> None:
        self.feed = feed
        self.cfg = cfg

    async def guarded(self, work: Callable[[], Any]) -> Response:
        """Run ``work`` off the event loop; map what can go wrong onto an HTTP status naming it."""
        try:
            got = await run_in_threadpool(work)
        except BadRequest as e:
            return JSONResponse(e.as_dict(), status_code=e.status)
        except StackError as e:
            return error(503, str(e))
        except QueryFailed as e:  # a service refused it (bad input it alone can judge), or nobody answered
            return error(504 if "did not answer" in str(e) else 422, str(e))
        except (protocol.ProtocolError, TimeoutError) as e:
            return error(502, str(e))
        return got if isinstance(got, Response) else JSONResponse(got)

    def _live(self) -> list[int]:
        return self.feed.client().envs()

    def _writable(self, what: str) -> None:
        if self.cfg.read_only:
            raise BadRequest("", f"this viewer is read-only ({what} is refused; LC_VIEWER_READ_ONLY)", 403)

    # ---- pages ------------------------------------------------------------------------------------------
    async def index(self, request: Request) -> Response:
        return FileResponse(_static_file("index.html"), media_type="text/html")

    # ---- the API -----------------------------------------------------------------------------------------
    async def envs(self, request: Request) -> Response:
        body = {
            "envs": list(self.feed.live),
            "connected": self.feed.connected,
            "error": self.feed.error,
            "read_only": self.cfg.read_only,
            "page_size": self.cfg.page_size,
            "fps": self.cfg.fps,
        }
        return JSONResponse(body, status_code=200 if self.feed.connected else 503)

    async def status(self, request: Request) -> Response:
        values = request.query_params.getlist("env")

        def work() -> Any:
            cl = self.feed.client()
            envs = parse_env_query(values, cl.envs()) if values else None
            return [protocol.to_plain(s) for s in cl.statuses(envs, timeout=self.cfg.query_timeout_s * 2)]

        return await self.guarded(work)

    async def post(self, request: Request, work: Callable[[Any], Any]) -> Response:
        """A POST endpoint: its JSON body (a 4xx naming what is wrong with it), then ``work(body)``, guarded."""
        try:
            body = await json_body(request)
        except BadRequest as e:
            return JSONResponse(e.as_dict(), status_code=e.status)
        return await self.guarded(lambda: work(body))

    async def say(self, request: Request) -> Response:
        def work(body: Any) -> Any:
            cl = self.feed.client()
            live = cl.envs()
            b = parse_say(body, live)
            if b.preview:  # as lc-client say --preview: the first live env unless told
                res = cl.say(b.text, b.envs or live[:1], timeout=self.cfg.say_timeout_s, preview=True)
                return say_answer(res)
            self._writable("say")
            return say_answer(cl.say(b.text, b.envs or None, timeout=self.cfg.say_timeout_s, keep=b.keep))

        return await self.post(request, work)

    async def confirm(self, request: Request) -> Response:
        def work(body: Any) -> Any:
            cl = self.feed.client()
            b = parse_confirm(body, cl.envs())
            self._writable("confirm")
            return say_answer(cl.confirm(b.id, b.envs or None, timeout=self.cfg.say_timeout_s))

        return await self.post(request, work)

    async def goal(self, request: Request) -> Response:
        def work(body: Any) -> Any:
            cl = self.feed.client()
            b = parse_goal(body, cl.envs())
            self._writable("goal")
            return [protocol.to_plain(cl.set_goal(e, b.goal)) for e in cl.target_envs(b.envs)]

        return await self.post(request, work)

    async def clear(self, request: Request) -> Response:
        def work(body: Any) -> Any:
            cl = self.feed.client()
            envs = parse_envs_only(body, cl.envs())
            self._writable("clear")
            return {"cleared": cl.clear(envs or None)}

        return await self.post(request, work)

    async def reset(self, request: Request) -> Response:
        def work(body: Any) -> Any:
            cl = self.feed.client()
            b = parse_reset(body, cl.envs())
            self._writable("reset")
            rep = cl.reset(b.seed, b.envs or None)
            return {"envs": list(rep.envs), "seeds": list(rep.seeds)}

        return await self.post(request, work)

    # ---- the tile stream ---------------------------------------------------------------------------------
    async def stream(self, ws: WebSocket) -> None:
        """Send the watched tiles' changed parts a few times a second; the page says which tiles it shows
        (``{"watch": [envs], "detail": env | null}``)."""
        await ws.accept()
        view: dict[str, Any] = {"watch": [], "detail": None}
        sent: dict[int, Sent] = {}

        async def listen() -> None:
            while True:
                msg = await ws.receive_text()
                try:
                    view.update(parse_view(msg, self.cfg.page_size))
                except BadRequest as e:
                    await ws.send_json({"t": "error", **e.as_dict()})

        async def push() -> None:
            last_envs: Any = None
            quiet_since = time.monotonic()
            while True:
                envs = {
                    "t": "envs",
                    "envs": list(self.feed.live),
                    "connected": self.feed.connected,
                    "error": self.feed.error,
                    "read_only": self.cfg.read_only,
                    "page_size": self.cfg.page_size,
                }
                if envs != last_envs:
                    last_envs = envs
                    await ws.send_json(envs)
                    quiet_since = time.monotonic()
                if self.feed.connected and view["watch"]:
                    try:
                        msgs = await run_in_threadpool(self.feed.updates, list(view["watch"]), sent, view["detail"])
                    except Exception as e:  # the stack going away mid-draw: tell the page, keep serving it
                        log.warning("tile update failed: %s", e)
                        msgs = [{"t": "error", "error": f"tile update failed: {e}", "field": ""}]
                    for m in msgs:
                        await ws.send_json(m)
                    if msgs:
                        quiet_since = time.monotonic()
                if time.monotonic() - quiet_since > KEEPALIVE_S:  # nothing changed: say the stream is still there
                    await ws.send_json({"t": "keepalive"})
                    quiet_since = time.monotonic()
                await anyio.sleep(1.0 / self.cfg.fps)

        async def until_closed(work: Callable[[], Any], scope: anyio.CancelScope) -> None:
            try:
                await work()
            except (WebSocketDisconnect, RuntimeError, OSError):  # the page went away (or its socket did)
                pass
            finally:
                scope.cancel()

        async with anyio.create_task_group() as tg:
            tg.start_soon(until_closed, listen, tg.cancel_scope)
            tg.start_soon(until_closed, push, tg.cancel_scope)


def parse_view(text: str, page_size: int) -> dict[str, Any]:
    """The page's ``{"watch": [env ids], "detail": env | null}``; at most four pages of tiles at once."""
    try:
        msg = json.loads(text)
    except json.JSONDecodeError as e:
        raise BadRequest("", f"not JSON: {e}", 400) from None
    if not isinstance(msg, dict):
        raise BadRequest("", "expected an object {watch, detail}", 400)
    out: dict[str, Any] = {}
    if "watch" in msg:
        w = msg["watch"]
        if not isinstance(w, list) or not all(isinstance(e, int) and not isinstance(e, bool) for e in w):
            raise BadRequest("watch", "must be a list of env ids")
        out["watch"] = list(dict.fromkeys(w))[: 4 * page_size]
    if "detail" in msg:
        d = msg["detail"]
        if d is not None and (isinstance(d, bool) or not isinstance(d, int)):
            raise BadRequest("detail", "must be an env id or null")
        out["detail"] = d
    return out


def _static_file(name: str) -> str:
    from importlib.resources import files

    return str(files(STATIC[0]).joinpath(STATIC[1], name))


def make_app(feed: Feed, cfg: ViewerConfig) -> Starlette:
    """The application; its lifespan starts the feed's session and closes it on shutdown."""
    v = Viewer(feed, cfg)

    @contextlib.asynccontextmanager
    async def lifespan(app: Starlette) -> AsyncIterator[None]:
        feed.start()
        try:
            yield
        finally:
            await run_in_threadpool(feed.close)

    routes = [
        Route("/", v.index),
        Route("/favicon.ico", lambda request: Response(status_code=204)),
        Route("/api/envs", v.envs),
        Route("/api/status", v.status),
        Route("/api/say", v.say, methods=["POST"]),
        Route("/api/confirm", v.confirm, methods=["POST"]),
        Route("/api/goal", v.goal, methods=["POST"]),
        Route("/api/clear", v.clear, methods=["POST"]),
        Route("/api/reset", v.reset, methods=["POST"]),
        WebSocketRoute("/ws", v.stream),
        Mount("/static", app=StaticFiles(packages=[STATIC]), name="static"),
    ]
    return Starlette(routes=routes, lifespan=lifespan)
