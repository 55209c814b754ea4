"""Screenshots of the browser viewer in headless chromium, for tests and docs.

Chromium's own `--screenshot` fires at a fixed (virtual) time, and the viewer's scene arrives over
a websocket that virtual time does not wait for: the shot could show a half-built scene. So this
drives chromium over the DevTools protocol instead: open the page, wait until its controls show
`ready_text` (the scene is sent before them), let software WebGL draw a few frames, capture.
"""

from __future__ import annotations

import base64
import itertools
import json
import os
import re
import shutil
import signal
import subprocess
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

from websockets.sync.client import connect

from tennislab.errors import UserError
from tennislab.io import atomic_path

# Software WebGL (SwiftShader): headless machines have no GPU.
CHROMIUM_FLAGS = (
    "--headless=new", "--no-sandbox", "--disable-gpu", "--use-gl=angle", "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader", "--hide-scrollbars", "--no-first-run", "--mute-audio",
)
# viser's client warns about software WebGL in a notification; docs images need it closed.
_CLOSE_NOTIFICATIONS = "document.querySelectorAll('.mantine-Notification-closeButton').forEach(b => b.click())"


def find_chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")


class _DevTools:
    """The DevTools protocol of one page: call(method, **params) -> result."""

    def __init__(self, ws_url: str):
        self._ws = connect(ws_url, max_size=64 * 1024 * 1024, open_timeout=30)
        self._ids = itertools.count(1)

    def call(self, method: str, **params) -> dict:
        msg_id = next(self._ids)
        self._ws.send(json.dumps({"id": msg_id, "method": method, "params": params}))
        while True:
            reply = json.loads(self._ws.recv(timeout=60))
            if reply.get("id") == msg_id:
                if "error" in reply:
                    raise RuntimeError(f"chromium {method}: {reply['error']}")
                return reply.get("result", {})

    def evaluate(self, expression: str):
        return self.call("Runtime.evaluate", expression=expression, returnByValue=True)["result"].get("value")

    def close(self) -> None:
        self._ws.close()


def screenshot(url: str, out: str | Path, width: int = 1280, height: int = 720, ready_text: str = "Playback",
               timeout_s: float = 90.0, settle_s: float = 3.0, chromium: str | None = None) -> Path:
    """Open `url` in headless chromium, wait for `ready_text` on the page, save a PNG to `out`."""
    chromium = chromium or find_chromium()
    if chromium is None:
        raise UserError("screenshots need chromium (Debian: apt-get install chromium; scripts/setup.sh does)")
    out = Path(out)
    # A throwaway profile: chromium's helper processes may still be writing to it as it goes.
    with tempfile.TemporaryDirectory(prefix="tennislab-chromium-", ignore_cleanup_errors=True) as profile:
        proc = subprocess.Popen(
            [chromium, *CHROMIUM_FLAGS, f"--window-size={width},{height}", "--remote-debugging-port=0",
             f"--user-data-dir={profile}", url],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True,
        )
        try:
            port = _devtools_port(proc, time.monotonic() + timeout_s)
            page = _DevTools(_page_socket(port, url))
            try:
                # the viewport itself at width x height (a headless window loses some to its frame)
                page.call("Emulation.setDeviceMetricsOverride", width=width, height=height, deviceScaleFactor=1,
                          mobile=False)
                deadline = time.monotonic() + timeout_s
                test = f"!!document.body && document.body.innerText.includes({json.dumps(ready_text)})"
                while not page.evaluate(test):
                    if time.monotonic() > deadline:
                        raise TimeoutError(f"'{ready_text}' did not appear on {url} within {timeout_s:.0f} s")
                    time.sleep(0.25)
                page.evaluate(_CLOSE_NOTIFICATIONS)
                time.sleep(settle_s)
                png = base64.b64decode(page.call("Page.captureScreenshot", format="png")["data"])
            finally:
                page.close()
        finally:
            _end_session(proc)
    with atomic_path(out) as tmp:
        Path(tmp).write_bytes(png)
    return out


def _end_session(proc: subprocess.Popen) -> None:
    """Stop chromium, then whatever of its helper processes (its own session) outlived it."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            pass
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pass


def _devtools_port(proc: subprocess.Popen, deadline: float) -> int:
    """Chromium prints 'DevTools listening on ws://HOST:PORT/...' on stderr once it is up."""
    assert proc.stderr is not None
    for line in proc.stderr:
        match = re.search(r"DevTools listening on ws://[^:]+:(\d+)/", line)
        if match:
            # keep draining stderr so chromium never blocks on a full pipe
            threading.Thread(target=proc.stderr.read, daemon=True).start()
            return int(match.group(1))
        if time.monotonic() > deadline:
            break
    raise RuntimeError(f"chromium did not start its DevTools server (exit code {proc.poll()})")


def _page_socket(port: int, url: str) -> str:
    """The DevTools websocket of the page that chromium opened on `url`."""
    for _ in range(100):
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as reply:
            pages = [t for t in json.load(reply) if t.get("type") == "page"]
        if pages:
            return pages[0]["webSocketDebuggerUrl"]
        time.sleep(0.1)
    raise RuntimeError(f"chromium opened no page for {url}")
