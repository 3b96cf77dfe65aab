"""The viewer's HTTP server (standard library only): the static page and a JSON API.

Routes (``SCAN`` is a scan id of the sheet, nothing else is accepted)::

    GET  /                          the page (static/index.html)
    GET  /static/NAME               files of static/ and static/vendor/ (listed, never joined)
    GET  /api/scans                 scan list with QA status
    GET  /api/scans/SCAN            mesh, landmarks, expected places, flags
    GET  /api/scans/SCAN/texture.png
    POST /api/scans/SCAN/landmarks  {"face_3d": 8 x 3, "ears_3d": {"left", "right"}} -> saved
    GET  /api/fits                  test scans; GET /api/fits/SCAN[/METHOD]: scan, prediction,
                                    distances, table
    GET  /api/model                 sliders; POST /api/model/base, /api/model/mesh,
                                    /api/model/codes

Every answer is JSON (or a PNG); every refused request gets a 4xx with ``{"error": ...}``
whose message names no absolute path. Landmark saves of one scan run one at a time; head
builds run one at a time, and a build made stale by a newer request of the same page
(``client``, ``seq``) stops early and answers ``{"cancelled": true}``.
"""

from __future__ import annotations

import json
import logging
import re
import threading
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

from i3dmm import io
from i3dmm.contract import ScanError
from i3dmm.viewer import fits, model, scans

log = logging.getLogger(__name__)

STATIC = Path(__file__).resolve().parent / "static"
TYPES = {".html": "text/html", ".js": "text/javascript", ".css": "text/css", ".png": "image/png"}
MAX_BODY = 1 << 20
#: Absolute paths in messages (a folder part, then the name that is kept).
ABSOLUTE = re.compile(r"(?<![\w.~-])/(?:[^\s'\"/:]+/)+([^\s'\"/:]*)")


class ProjectError(Exception):
    """A result the request needs exists but cannot be used (answered 409)."""


def static_files() -> dict[str, Path]:
    """URL name -> file of the page's static folder (the only files the server sends)."""
    out = {}
    for folder, prefix in ((STATIC, ""), (STATIC / "vendor", "vendor/")):
        for p in folder.iterdir():
            if p.is_file() and p.suffix in TYPES:
                out[prefix + p.name] = p
    return out


def public_message(text: str, root: Path) -> str:
    """``text`` with the project root dropped from paths and other absolute paths cut to
    their file name (error bodies name no absolute path)."""
    text = text.replace(str(root) + "/", "")
    return ABSOLUTE.sub(lambda m: m.group(1) or "/", text)


@dataclass
class ViewerApp:
    """The server's state: the project, the static files, the model (loaded on first use),
    one lock per scan for landmark saves, the head-build lock and each page's latest
    head request."""

    project: scans.Project
    device: str = "cpu"
    files: dict = field(default_factory=static_files)
    lock: threading.Lock = field(default_factory=threading.Lock)
    build_lock: threading.Lock = field(default_factory=threading.Lock)
    scan_locks: dict = field(default_factory=dict)
    latest: dict = field(default_factory=dict)
    _session: model.ModelSession | None = None

    def session(self) -> model.ModelSession:
        with self.lock:
            if self._session is None:
                rel = self.project.results.model
                path = self.project.result("model")
                if not path.exists():
                    raise FileNotFoundError(f"{rel} does not exist yet")
                try:
                    self._session = model.open_model(
                        path, self.project.apps, self.device, self.project.extract
                    )
                except Exception as exc:  # a truncated or foreign file: say which
                    raise ProjectError(f"{rel} cannot be read: {exc}") from exc
            return self._session

    def scan_lock(self, scan: str) -> threading.Lock:
        with self.lock:
            return self.scan_locks.setdefault(scan, threading.Lock())

    def fitted(self) -> dict[str, Path]:
        """Test scan -> latents of its fit, for the fits that exist."""
        out = {}
        for s in self.project.test_scans:
            p = self.project.result("fit_latents", scan=s)
            if p.exists():
                out[s] = p
        return out

    def claim(self, client, seq) -> callable:
        """Record ``seq`` as the newest head request of page ``client`` -> ``stale()``."""
        if not isinstance(client, str) or len(client) > 64 or not isinstance(seq, int):
            return lambda: False  # a request without a page id is never replaced
        with self.lock:
            if seq > self.latest.get(client, -1):
                self.latest[client] = seq
        return lambda: self.latest.get(client, -1) != seq


def _codes(app: ViewerApp, body: dict):
    session = app.session()
    zg, zc = model.base_codes(session, body.get("base", {}), app.fitted())
    return session, *model.apply_offsets(session, zg, zc, body.get("offsets", {}))


def _model_mesh(app: ViewerApp, body: dict) -> dict:
    stale = app.claim(body.get("client"), body.get("seq"))
    session, zg, zc = _codes(app, body)
    resolution = body.get("resolution", 0)
    if not isinstance(resolution, int):
        raise ValueError(f"resolution must be an integer, got {resolution!r}")
    with app.build_lock:
        mesh, seconds = model.head_mesh(session, zg, zc, resolution, app.device, stale)
    out = {"mesh": scans.mesh_arrays(mesh), "seconds": seconds, "faces": len(mesh.faces)}
    return out | {"coefficients": model.coefficients(session, zg, zc), "resolution": resolution}


def _model_base(app: ViewerApp, body: dict) -> dict:
    session = app.session()
    zg, zc = model.base_codes(session, body.get("base", {}), app.fitted())
    return {"coefficients": model.coefficients(session, zg, zc)}


def _model_codes(app: ViewerApp, body: dict) -> dict:
    session, zg, zc = _codes(app, body)
    return model.codes_document(session, body.get("base"), zg, zc, body.get("offsets", {}))


def _save(app: ViewerApp, scan: str, body: dict) -> dict:
    scan = scans.scan_row(app.project, scan).name  # KeyError before anything else
    with app.scan_lock(scan):
        path = scans.save_landmarks(app.project, scan, body.get("face_3d"), body.get("ears_3d"))
    return {"saved": scan, "file": path.name, "view": scans.scan_view(app.project, scan)}


def route_get(app: ViewerApp, parts: list[str]):
    """GET /api/... -> a JSON-able object or PNG bytes; KeyError for unknown routes/ids."""
    p = app.project
    if parts == ["scans"]:
        return scans.scan_list(p)
    if len(parts) == 2 and parts[0] == "scans":
        return scans.scan_view(p, scans.scan_row(p, parts[1]).name)
    if len(parts) == 3 and parts[0] == "scans" and parts[2] == "texture.png":
        png = scans.texture_png(p, scans.scan_row(p, parts[1]).name)
        if png is None:
            raise KeyError("no texture")
        return png
    if parts == ["fits"]:
        return {"fits": fits.fit_list(p), "fitted": sorted(app.fitted())}
    if len(parts) in (2, 3) and parts[0] == "fits":
        method = parts[2] if len(parts) == 3 else "i3dmm"
        return fits.fit_view(p, scans.scan_row(p, parts[1]).name, method)
    if parts == ["model"]:
        return model.model_info(app.session()) | {"fits": sorted(app.fitted())}
    raise KeyError("/".join(parts))


def route_post(app: ViewerApp, parts: list[str], body: dict):
    if len(parts) == 3 and parts[0] == "scans" and parts[2] == "landmarks":
        return _save(app, parts[1], body)
    routes = {"mesh": _model_mesh, "base": _model_base, "codes": _model_codes}
    if len(parts) == 2 and parts[0] == "model" and parts[1] in routes:
        return routes[parts[1]](app, body)
    raise KeyError("/".join(parts))


def read_body(headers, rfile) -> dict:
    """A request's JSON object body (``Content-Length`` bytes, at most :data:`MAX_BODY`);
    ``ValueError`` (400) for a bad length or body, ``OverflowError`` (413) for a large one."""
    raw = headers.get("Content-Length")
    if raw is None or raw.strip() == "":
        return {}
    if not re.fullmatch(r"\s*\d{1,12}\s*", raw):
        raise ValueError(f"Content-Length must be a non-negative integer, got {raw[:20]!r}")
    n = int(raw)
    if n > MAX_BODY:
        raise OverflowError(f"body of {n} bytes is over the {MAX_BODY} byte limit")
    data = rfile.read(n) if n else b""
    if len(data) != n:
        raise ValueError(f"body ended after {len(data)} of {n} bytes")
    try:
        body = json.loads(data.decode("utf-8")) if data.strip() else {}
    except RecursionError as exc:
        raise ValueError("body JSON is nested too deeply") from exc
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"body is not JSON ({exc})") from exc
    if not isinstance(body, dict):
        raise ValueError("body must be a JSON object")
    return body


class Handler(BaseHTTPRequestHandler):
    """Requests of one connection; ``app`` is set on the subclass made by :func:`make_server`."""

    app: ViewerApp

    def log_message(self, fmt, *args):  # the standard handler prints to stderr
        log.debug(fmt, *args)

    def _send(self, code: int, body: bytes, ctype: str) -> None:
        self.send_response(code)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        try:
            self.wfile.write(body)
        except (BrokenPipeError, ConnectionResetError):  # the page dropped a stale request
            log.debug("%s %s: the client went away", self.command, self.path)

    def _json(self, code: int, obj) -> None:
        self._send(code, json.dumps(obj, allow_nan=False).encode(), "application/json")

    def _error(self, code: int, text: str) -> None:
        self._json(code, {"error": public_message(text, self.app.project.root)})

    def _dispatch(self, fn) -> None:
        try:
            out = fn()
        except model.Cancelled:
            self._json(200, {"cancelled": True})
        except KeyError as exc:
            self._error(404, f"not found: {exc.args[0] if exc.args else ''}")
        except (FileNotFoundError, ProjectError) as exc:
            self._error(409, str(exc))
        except (ScanError, ValueError, TypeError, RecursionError) as exc:
            self._error(400, str(exc))
        except Exception as exc:  # a bug: the page still gets an answer that says what
            log.exception("%s %s failed", self.command, self.path)
            self._error(500, f"{type(exc).__name__}: {exc}")
        else:
            if isinstance(out, bytes):
                self._send(200, out, "image/png")
            else:
                self._json(200, out)

    def do_GET(self) -> None:  # noqa: N802 (http.server's name)
        path = self.path.split("?", 1)[0]
        if path in ("/", "/index.html"):
            path = "/static/index.html"
        if path.startswith("/static/"):
            f = self.app.files.get(path[len("/static/") :])
            if f is None:
                self._json(404, {"error": "not found"})
            else:
                self._send(200, io.read_bytes(f), TYPES[f.suffix])
            return
        if path.startswith("/api/"):
            self._dispatch(lambda: route_get(self.app, path[5:].strip("/").split("/")))
            return
        self._json(404, {"error": "not found"})

    def do_POST(self) -> None:  # noqa: N802
        path = self.path.split("?", 1)[0]
        try:
            body = read_body(self.headers, self.rfile)
        except OverflowError as exc:
            self.close_connection = True  # the body is never read
            self._error(413, str(exc))
            return
        except ValueError as exc:
            self.close_connection = True
            self._error(400, str(exc))
            return
        if not path.startswith("/api/"):
            self._json(404, {"error": "not found"})
            return
        self._dispatch(lambda: route_post(self.app, path[5:].strip("/").split("/"), body))


def make_server(app: ViewerApp, host: str, port: int) -> ThreadingHTTPServer:
    """A server for ``app`` on ``host:port`` (port 0: a free one); not started."""
    handler = type("BoundHandler", (Handler,), {"app": app})
    server = ThreadingHTTPServer((host, port), handler)
    server.daemon_threads = True
    return server


def serve(config_path, port: int | None = None, host: str | None = None, root=None, device="cpu"):
    """``i3dmm view``: serve the project of ``config_path`` until interrupted."""
    import torch

    project = scans.load_project(config_path, root)
    v = project.apps.viewer
    torch.set_num_threads(v.threads)
    port = v.port if port is None else port
    server = make_server(ViewerApp(project, device), host or v.host, port)
    h, p = server.server_address[:2]
    print(f"i3dmm viewer on http://{h}:{p}/ (Ctrl-C to stop)", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
