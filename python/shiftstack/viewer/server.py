"""`shiftstack view DIR`: a local web page that follows a stack as it renders.

The server binds 127.0.0.1 only and answers a fixed set of routes; every file it reads is
named by the route (a preview image, the reference, frame k of the manifest), never by the
request's path, so nothing outside DIR can be reached. Images go to the page as half floats
(the page applies exposure and the sRGB curve itself); changes are pushed as server-sent
events. By default the server also keeps the previews up to date (like `shiftstack watch`),
unless another process (`render --preview`, `watch`) already does.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import threading
import time
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any
from urllib.parse import unquote, urlsplit

import numpy as np

from ..errors import ShiftstackError, StackFormatError
from ..io.exr import read_channels
from ..io.stackdir import frame_path, read_manifest, stack_dir
from ..preview import PREVIEW_DIR, PROGRESS_FILE, stack_state, update_preview
from ..render import REFERENCE_FILE

__all__ = ["Viewer", "serve", "state_token"]

STATIC = Path(__file__).with_name("static")
_STATIC_FILES = {"/": ("index.html", "text/html; charset=utf-8"),
                 "/app.js": ("app.js", "text/javascript; charset=utf-8"),
                 "/style.css": ("style.css", "text/css; charset=utf-8")}
#: Seconds a change may wait for another process's preview before the viewer makes its own.
PREVIEW_GRACE = 2.0
HALF_MAX = 65504.0


def state_token(d: Path) -> str:
    """A short hash of everything the page shows: frames, reference, previews."""
    parts = [stack_state(d)]
    for name in ("average.exr", "filtered.exr", "error_map.exr", PROGRESS_FILE):
        try:
            st = (d / PREVIEW_DIR / name).stat()
            parts.append((name, st.st_size, st.st_mtime_ns))
        except OSError:
            parts.append((name, None))
    return hashlib.sha1(repr(parts).encode()).hexdigest()[:16]


def _half_rgb(path: Path) -> tuple[int, int, bytes]:
    ch = read_channels(path)
    missing = [c for c in "RGB" if c not in ch]
    if missing:
        raise StackFormatError(f"{path}: no channel {', '.join(missing)}")
    img = np.stack([ch["R"], ch["G"], ch["B"]], axis=-1)
    img = np.nan_to_num(img, nan=0.0, posinf=HALF_MAX, neginf=-HALF_MAX)
    img = np.clip(img, -HALF_MAX, HALF_MAX).astype("<f2")
    return img.shape[1], img.shape[0], img.tobytes()


class Viewer:
    """What the request handlers share: the stack folder and the preview keeper."""

    def __init__(self, path: str | os.PathLike[str], *, update: bool = True,
                 interval: float = 0.5, log: Any = None, **params: Any) -> None:
        self.dir = stack_dir(path)
        self.update = update
        self.interval = interval
        self.params = params
        self.log = log or (lambda m: print(m, file=sys.stderr, flush=True))
        self.stop = threading.Event()
        self.preview_error: str | None = None

    def image_path(self, name: str) -> Path:
        """The file behind an image route; StackFormatError for anything else."""
        if name in ("average", "filtered"):
            return self.dir / PREVIEW_DIR / f"{name}.exr"
        if name == "error":  # the estimated error's heat map (`render --until`)
            return self.dir / PREVIEW_DIR / "error_map.exr"
        if name == "reference":
            return self.dir / REFERENCE_FILE
        if name.startswith("frame/") and name[6:].isdigit():
            m = read_manifest(self.dir)
            k = int(name[6:])
            if k < len(m.frames):
                return frame_path(self.dir, m.frames[k].file)
        raise StackFormatError(f"no image {name!r}")

    def state(self) -> dict[str, Any]:
        d = self.dir
        out: dict[str, Any] = {"path": str(d), "token": state_token(d), "stack": None,
                               "progress": None, "images": {}, "preview_error": self.preview_error}
        try:
            m = read_manifest(d)
        except StackFormatError as e:
            out["waiting"] = str(e)
            return out
        out["stack"] = {"width": m.width, "height": m.height, "frames_done": len(m.frames),
                        "frames_planned": m.extra.get("frames_planned", len(m.frames)),
                        "spp": [f.extra.get("spp") for f in m.frames]}
        try:
            out["progress"] = json.loads((d / PREVIEW_DIR / PROGRESS_FILE).read_text("utf-8"))
        except (OSError, ValueError):
            pass
        for name in ("average", "filtered", "reference", "error"):
            out["images"][name] = self.image_path(name).is_file()
        return out

    def keep_previews(self) -> None:
        """Rewrites the previews when the stack changed and nobody else did within the
        grace period; runs until `stop` is set."""
        changed_at: float | None = None
        while not self.stop.is_set():
            current = stack_state(self.dir)
            done = _previewed_state(self.dir)
            if current is not None and repr(current) != done:
                changed_at = changed_at or time.monotonic()
                if time.monotonic() - changed_at >= PREVIEW_GRACE or done is None:
                    try:
                        update_preview(self.dir, **self.params)
                        self.preview_error = None
                    except (ShiftstackError, ValueError, OSError) as e:
                        self.preview_error = str(e)
                        self.log(f"preview not updated: {e}")
                    changed_at = None
            else:
                changed_at = None
            self.stop.wait(self.interval)


def _previewed_state(d: Path) -> str | None:
    try:
        data = json.loads((d / PREVIEW_DIR / PROGRESS_FILE).read_text("utf-8"))
    except (OSError, ValueError):
        return None
    return data.get("state") if isinstance(data, dict) else None


class _Handler(BaseHTTPRequestHandler):
    viewer: Viewer
    server_version = "shiftstack-view"

    def log_message(self, fmt: str, *args: Any) -> None:  # quiet: the page polls
        pass

    def _send(self, status: int, body: bytes, ctype: str, extra: dict[str, str] | None = None) -> None:
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        for k, v in (extra or {}).items():
            self.send_header(k, v)
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, data: Any, status: int = 200) -> None:
        self._send(status, json.dumps(data).encode(), "application/json")

    def _not_found(self) -> None:
        self._json({"error": "not found"}, HTTPStatus.NOT_FOUND)

    def do_HEAD(self) -> None:
        self.do_GET()

    def do_GET(self) -> None:
        route = unquote(urlsplit(self.path).path)
        v = self.viewer
        try:
            if route in _STATIC_FILES:
                name, ctype = _STATIC_FILES[route]
                self._send(200, (STATIC / name).read_bytes(), ctype)
            elif route == "/api/state":
                self._json(v.state())
            elif route == "/api/events":
                self._events()
            elif route.startswith("/api/image/"):
                path = v.image_path(route[len("/api/image/"):])
                if not path.is_file():
                    return self._not_found()
                w, h, data = _half_rgb(path)
                self._send(200, data, "application/octet-stream",
                           {"X-Width": str(w), "X-Height": str(h)})
            else:
                self._not_found()
        except StackFormatError:
            self._not_found()
        except (BrokenPipeError, ConnectionResetError):
            pass

    def _events(self) -> None:
        """Server-sent events: `update` with the new token whenever it changes."""
        self.send_response(200)
        self.send_header("Content-Type", "text/event-stream")
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        v, last, beat = self.viewer, None, time.monotonic()
        while not v.stop.is_set():
            token = state_token(v.dir)
            if token != last:
                self.wfile.write(f"event: update\ndata: {token}\n\n".encode())
                self.wfile.flush()
                last = token
            elif time.monotonic() - beat > 15:
                self.wfile.write(b": keep-alive\n\n")
                self.wfile.flush()
                beat = time.monotonic()
            v.stop.wait(0.3)


def serve(path: str | os.PathLike[str], *, port: int = 8000, update: bool = True,
          ready: Any = None, log: Any = None, **params: Any) -> None:
    """Serves the viewer of `path` on 127.0.0.1:`port` (0: any free port) until interrupted.
    `ready(url)` is called once it listens."""
    viewer = Viewer(path, update=update, log=log, **params)
    if not viewer.dir.is_dir():
        raise StackFormatError(f"{viewer.dir}: no such folder")
    handler = type("Handler", (_Handler,), {"viewer": viewer})
    httpd = ThreadingHTTPServer(("127.0.0.1", port), handler)
    httpd.daemon_threads = True
    url = f"http://127.0.0.1:{httpd.server_address[1]}/"
    keeper = threading.Thread(target=viewer.keep_previews, name="shiftstack-previews", daemon=True)
    if update:
        keeper.start()
    viewer.log(f"shiftstack view: {viewer.dir} at {url} (Ctrl-C to stop)")
    if ready is not None:
        ready(url)
    try:
        httpd.serve_forever(poll_interval=0.2)
    finally:
        viewer.stop.set()
        httpd.server_close()
