"""The FastAPI application: routers under /v1, the token middleware, the model, the jobs."""

from __future__ import annotations

import logging
from contextlib import asynccontextmanager
from functools import partial
from pathlib import Path
from urllib.parse import quote

import torch
from fastapi import FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.openapi.utils import get_openapi
from fastapi.responses import HTMLResponse, JSONResponse, Response
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import ClientDisconnect
from starlette.routing import Match

from mtnet import __version__
from server.batching import Batcher
from server.deps import Context
from server.jobs.cleanup import sweep
from server.jobs.sqlite import SQLiteJobQueue
from server.jobs.video import load_result, run_video_job
from server.jobs.worker import WorkerPool
from server.media import json_error
from server.memory import limit_arenas
from server.routes import health, jobs, models, pages, predict, reflex, stream, videos
from server.security import RedactTokenFilter, TokenMiddleware
from server.settings import Settings, weak_token_warning
from server.uploads import BodyLimitMiddleware
from server.viewer import proxy as viewer_proxy
from server.viewer.bridge import Viewer

log = logging.getLogger("server")
JOBS_DB = "jobs.sqlite3"


class DataDirInUse(RuntimeError):
    """Another server process holds the data directory's lock."""

DESCRIPTION = """
Predict the 3-axis force on each taxel of a robot hand from RGB video (MTNet).

* `POST /v1/predict`: one window of K frames -> forces, contacts, per-finger maxima (dynamically batched).
* `POST /v1/videos` -> a job; `GET /v1/jobs/{id}`, `/events` (server-sent events), `/result?format=json|npz|csv`.
* `POST /v1/reflex`: the reflex simulator over a force sequence.
* `WS /v1/stream`: frames in, predictions and reflex events out (its protocol: docs/server.md, the live stream's protocol).

When the server has a token, every route needs it: `Authorization: Bearer TOKEN`, or `?token=TOKEN`
where headers cannot be set (browsers, WebSockets; open these docs as `/docs?token=TOKEN`).
"""


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()
    settings.check_access()
    if warning := weak_token_warning(settings):
        log.warning(warning)

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        from mtnet.predict import Predictor, demo_checkpoint

        limit_arenas(settings.malloc_arenas)  # before the server's own threads start
        torch.set_num_threads(settings.torch_threads)
        RedactTokenFilter.install()
        ckpt = settings.checkpoint if settings.checkpoint is not None else demo_checkpoint()
        predictor = Predictor(ckpt, fast=settings.fast_inference, feature_cache=settings.feature_cache)
        data = settings.data_dir
        data.mkdir(parents=True, exist_ok=True)
        _lock_data_dir(data)  # one server per data directory: recovery assumes it (held since preflight)
        queue = SQLiteJobQueue(data / JOBS_DB)
        for job in queue.recover(settings.job_max_attempts):
            log.warning("job %s was running when the server stopped: now %s", job.id, job.state)
        removed, kept = sweep(data / "jobs", queue)
        for path in removed:
            log.warning("removed %s, left by a server that was killed while writing it", path)
        if kept:  # never deleted: the database is what lost them
            log.warning("%d job folder(s) in %s have no job in the database (%s), which was emptied, damaged or replaced: "
                        "kept, not listed; put back a copy of the database to see them again, or move them away",
                        len(kept), data / "jobs", ", ".join(p.name for p in kept[:3]) + (" ..." if len(kept) > 3 else ""))
        pool = WorkerPool(queue, {}, settings.workers)
        pool.handlers["video"] = partial(_video_handler, predictor=predictor, queue=queue, settings=settings)
        batcher = Batcher(predictor, settings.max_batch, settings.max_batch_wait_ms / 1000, settings.predict_queue,
                          settings.predict_throttle_s)
        app.state.ctx = Context(settings, predictor, queue, pool, batcher, checkpoint=str(ckpt))
        # the 3D view: viser on loopback, reached only through /viewer (behind the token middleware)
        app.state.viewer = Viewer(predictor.hand, partial(load_result, data))
        app.state.viewer.start()
        batcher.start()
        pool.start()
        try:
            yield
        finally:
            app.state.viewer.stop()
            pool.stop()
            batcher.stop()
            queue.close()
            _unlock_data_dir(data)

    app = FastAPI(
        title="Mirror Touch", version=__version__, description=DESCRIPTION, lifespan=lifespan,
        docs_url=None, redoc_url=None, openapi_url="/openapi.json",
    )  # fmt: skip
    app.add_middleware(BodyLimitMiddleware, limit=(settings.max_body_bytes, "max_body_bytes"),
                       limits={"/v1/predict": (settings.max_image_bytes, "max_image_bytes")})
    app.add_middleware(TokenMiddleware, token=settings.token,  # added last: runs first
                       https=(settings.public_url or "").lower().startswith("https://"))
    for r in (health, models, predict, videos, jobs, reflex, stream):
        app.include_router(r.router, prefix="/v1")
    # the browser demo: pages, their static files, the 3D view's proxy (docs/demo.md)
    app.include_router(pages.api, prefix="/v1")
    app.include_router(viewer_proxy.api, prefix="/v1")
    app.include_router(pages.router)
    app.include_router(viewer_proxy.router)
    app.mount("/static", pages.static_files(), name="static")

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError):
        parts = []
        for e in exc.errors()[:8]:
            if e.get("type") == "json_invalid":  # as /v1/predict words it: where, and what is wrong
                where = e.get("loc", ("body", "?"))[-1]
                return JSONResponse({"detail": f"malformed JSON at character {where}: {(e.get('ctx') or {}).get('error', e.get('msg'))}"}, status_code=422)
            loc = ".".join(str(x) for x in e.get("loc", ()))
            parts.append(f"{loc}: {e.get('msg')}")
        return JSONResponse({"detail": "invalid request: " + "; ".join(parts), "errors": _jsonable(exc.errors()[:8])}, status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException):
        if exc.status_code == 400 and exc.detail == FASTAPI_BODY_ERROR and exc.__cause__ is not None:
            # FastAPI's answer to a JSON body that fails to parse other than by a syntax error (nested
            # past the recursion limit, bytes that are not UTF-8): vague, and not the routes' 422
            return JSONResponse({"detail": f"malformed JSON: {json_error(exc.__cause__)}"}, status_code=422)
        if exc.status_code == 405:  # Starlette names the methods of the first route of the path alone
            exc.headers = {**(exc.headers or {}), "Allow": ", ".join(allowed_methods(request.app, request.scope))}
        return await http_exception_handler(request, exc)

    @app.exception_handler(ClientDisconnect)
    async def _client_gone(request: Request, exc: ClientDisconnect):
        # A client that closed its connection while its body still arrived (a closed tab, a cancelled
        # upload): one line, not Starlette's 60-line traceback. Nothing was kept: the route had not
        # stored anything yet (the spooled part is closed by the multipart parser) and no job exists.
        who = f"{request.client.host}:{request.client.port}" if request.client else "the client"
        log.warning("%s %s: the client (%s) went away during the upload, before its body had all arrived; nothing of it "
                    "was kept", request.method, request.url.path, who)
        return Response(status_code=400)  # no one reads it

    # /docs works offline: Swagger UI's files come from the fastapi-offline package, not a CDN
    import fastapi_offline
    from fastapi.staticfiles import StaticFiles

    assets = Path(fastapi_offline.__file__).parent / "static"
    app.mount("/docs/static", StaticFiles(directory=assets), name="docs-static")

    @app.get("/docs", include_in_schema=False)
    async def docs(request: Request) -> HTMLResponse:
        token = request.query_params.get("token")
        q = f"?token={quote(token)}" if token else ""  # a browser sends no header for these: pass the token on
        return get_swagger_ui_html(
            openapi_url=app.openapi_url + q, title="Mirror Touch API", swagger_js_url=f"/docs/static/swagger-ui-bundle.js{q}",
            swagger_css_url=f"/docs/static/swagger-ui.css{q}", swagger_favicon_url=f"/docs/static/favicon.png{q}",
        )  # fmt: skip

    def openapi():
        if app.openapi_schema:
            return app.openapi_schema
        schema = get_openapi(title=app.title, version=app.version, description=app.description, routes=app.routes)
        comps = schema.setdefault("components", {})
        comps["securitySchemes"] = {
            "bearer": {"type": "http", "scheme": "bearer", "description": "Required when the server has a token."},
            "query": {"type": "apiKey", "in": "query", "name": "token"},
        }
        # the predict body's schema refers to the PredictRequest component
        comps.setdefault("schemas", {}).setdefault("PredictRequest", predict.PredictRequest.model_json_schema())
        if settings.token:
            schema["security"] = [{"bearer": []}, {"query": []}]
        document_errors(schema, token=bool(settings.token))
        app.openapi_schema = schema
        return schema

    app.openapi = openapi
    return app


def document_errors(schema: dict, token: bool) -> None:
    """Give every error answer in ``schema`` the body the server really sends
    (``ErrorBody``: a ``detail`` line, and ``errors`` on a validation 422) instead of
    FastAPI's ``HTTPValidationError``, which this app's handler never answers; with a
    token, every operation can answer 401."""
    from server.schemas import ErrorBody

    comps = schema.setdefault("components", {}).setdefault("schemas", {})
    comps["ErrorBody"] = ErrorBody.model_json_schema()
    body = {"application/json": {"schema": {"$ref": "#/components/schemas/ErrorBody"}}}
    for ops in schema.get("paths", {}).values():
        for op in ops.values():
            responses = op.setdefault("responses", {})
            if token:
                responses.setdefault("401", {"description": "No token, or the wrong one"})
            for code, response in responses.items():
                if code[0] in "45":
                    response["content"] = body
                    if response.get("description") == "Validation Error":
                        response["description"] = "A parameter or the body is not valid"
    for unused in ("HTTPValidationError", "ValidationError"):
        comps.pop(unused, None)


def preflight(settings: Settings) -> None:
    """Find what would stop the server at start-up before it starts, so that
    ``mtnet serve`` and ``mtnet demo`` can say it in one line (inside uvicorn's
    start-up the same error comes as a long traceback): access without a
    token, a checkpoint that does not load, a data directory that cannot be
    made or that another server holds, a job database that cannot be read.

    The data directory's lock stays held from here on, for the lifespan to take over: let go in
    between, a second server started at the same instant could pass this check too, and fail
    inside uvicorn's start-up with a traceback instead of this line."""
    from mtnet.checkpoint import load_checkpoint
    from mtnet.predict import demo_checkpoint

    settings.check_access()
    load_checkpoint(settings.checkpoint if settings.checkpoint is not None else demo_checkpoint())
    try:
        settings.data_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"cannot use {settings.data_dir} as the data directory ({exc.strerror}); give another --data-dir") from None
    _lock_data_dir(settings.data_dir)
    try:
        SQLiteJobQueue(settings.data_dir / JOBS_DB).close()  # a damaged job database, or a newer server's
    except BaseException:
        _unlock_data_dir(settings.data_dir)
        raise


_LOCKS: dict[Path, object] = {}  # data directory -> its lock file, held by this process


def _lock_data_dir(data):
    """An exclusive lock on DATA/server.lock for the life of the process (the OS drops it when the process
    dies). Taken again in the same process (preflight, then the lifespan), it is the lock already held:
    flock locks belong to an open file, so a second open here would be refused as another server's."""
    import fcntl

    key = Path(data).resolve()
    if key in _LOCKS:
        return _LOCKS[key]
    fh = open(key / "server.lock", "a+")  # noqa: SIM115 - held open for the server's life
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        fh.close()
        raise DataDirInUse(f"another server is using the data directory {data}; stop it, or give this one its own --data-dir") from None
    _LOCKS[key] = fh
    return fh


def _unlock_data_dir(data) -> None:
    fh = _LOCKS.pop(Path(data).resolve(), None)
    if fh is not None:
        fh.close()


def _video_handler(job, pool, predictor, queue, settings):
    return run_video_job(job, pool, predictor, queue, settings.data_dir, settings.job_chunk_frames, settings.job_throttle_s,
                         settings.job_threads)


FASTAPI_BODY_ERROR = "There was an error parsing the body"  # fastapi.routing's detail for a body that failed to parse


HTTP_METHODS = ("DELETE", "GET", "HEAD", "OPTIONS", "PATCH", "POST", "PUT")


def allowed_methods(app, scope) -> list[str]:
    """Every method some route answers at ``scope``'s path, for a 405's Allow header: each asked
    of the routes in turn (FastAPI nests an included router's routes in one route of its own)."""
    return [m for m in HTTP_METHODS if any(r.matches({**scope, "method": m})[0] == Match.FULL for r in app.router.routes)]


def _jsonable(errors):
    out = []
    for e in errors:
        # not "input": it may be huge, or hold the NaN that made it invalid (not JSON)
        out.append({k: (v if isinstance(v, (str, int, bool, type(None))) else list(v) if k == "loc" else str(v))
                    for k, v in e.items() if k not in ("ctx", "input", "url")})  # fmt: skip
    return out
