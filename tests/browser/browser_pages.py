"""What the browser tests need besides Playwright itself: the system Chromium, the served command as a subprocess
with its printed URLs, an offline network guard with a record of what the pages tried to reach, and readers for
the two pages (the Rerun web viewer's canvas and state, the Viser page's DOM).

The Rerun viewer is one WebGL canvas (egui), so what it shows is read from screenshots of the region where the
blueprint puts a view, and which layout is active from `window._handle.viewer_state()` (protobuf bytes that carry
the active recording, timeline and the names of the views in use).
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import cv2
import numpy as np

# WebGL2 in a machine without a GPU: ANGLE on SwiftShader (Rerun needs WebGL2; Chromium blocks SwiftShader unless
# told it is wanted).
CHROMIUM_ARGS = ("--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist")
WAIT_S = 180.0  # one condition on a 2-core machine shared with other jobs: the first scene alone can take a minute

# Requests the served Rerun web viewer makes that Rerun 0.41 offers no switch for (the test blocks them; the page
# works without them):
# - fonts.googleapis.com / fonts.gstatic.com: a Google Fonts <link> hard-coded in the bundled index.html;
# - tel.rerun.io: the wasm viewer's analytics posts (`/api/pog`), compiled in;
# - api.github.com: the viewer's "is there a newer release" check.
UNAVOIDABLE_HOSTS = frozenset({"fonts.googleapis.com", "fonts.gstatic.com", "tel.rerun.io", "api.github.com"})
# The wasm's failed fetch of one of those requests surfaces as this console error, with no URL attached.
_WASM_FETCH_ERROR = re.compile(r"^TypeError: Failed to fetch\s+at __wbg_fetch_\w+ \(http://127\.0\.0\.1:\d+/re_viewer\.js")
_LOCAL_URL = re.compile(r"^(https?|wss?)://(127\.0\.0\.1|localhost|\[::1\])(:\d+)?(/|$)")


def find_chromium() -> str | None:
    """The system Chromium ($GOALFLOW_CHROMIUM, Debian's /usr/bin/chromium, or chromium on PATH)."""
    for candidate in (os.environ.get("GOALFLOW_CHROMIUM"), "/usr/bin/chromium", shutil.which("chromium"),
                      shutil.which("chromium-browser")):
        if candidate and Path(candidate).is_file() and os.access(candidate, os.X_OK):
            return candidate
    return None


def wait_for(condition: Callable[[], Any], what: str, timeout: float = WAIT_S, poll_s: float = 0.2) -> Any:
    """The first truthy value of `condition()`; AssertionError naming `what` after `timeout` seconds."""
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(poll_s)


# -- the served command -------------------------------------------------------------------------------------------


@dataclass
class ServedCommand:
    """A running `goalflow-viz serve` / `scene --interactive` and the two URLs it printed."""

    process: subprocess.Popen[str]
    lines: list[str]
    viser_url: str
    rerun_url: str

    def stop(self) -> int | None:
        """Ctrl-C, as a user would; kill if it does not exit."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=10)
        return self.process.returncode


def start_served(arguments: Sequence[str], timeout: float = WAIT_S) -> ServedCommand:
    """Run `goalflow-viz ARGUMENTS` on free ports and wait for both printed URLs."""
    executable = Path(sys.executable).with_name("goalflow-viz")
    command = [str(executable), *arguments, "--port" if arguments[0] == "serve" else "--viser-port", "0",
               "--grpc-port", "0", "--web-port", "0"]
    process = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                               text=True, bufsize=1)
    lines: list[str] = []
    assert process.stdout is not None
    stdout = process.stdout
    threading.Thread(target=lambda: lines.extend(line.rstrip() for line in stdout), daemon=True).start()

    def urls() -> dict[str, str] | None:
        if process.poll() is not None:
            raise AssertionError(f"{' '.join(command)} exited with {process.returncode}:\n" + "\n".join(lines))
        found = {line.split(":", 1)[0]: line.split(": ", 1)[1].strip() for line in list(lines)
                 if line.startswith(("Viser controls:", "Rerun viewer:"))}
        return found if len(found) == 2 else None

    try:
        found = wait_for(urls, f"the URLs printed by {' '.join(command)}", timeout)
    except BaseException:
        process.kill()
        raise
    return ServedCommand(process, lines, found["Viser controls"], found["Rerun viewer"])


# -- network guard and console --------------------------------------------------------------------------------------


@dataclass
class PageLog:
    """Every non-local request a browser context attempted (all blocked) and every console error of its pages."""

    blocked: list[str] = field(default_factory=list)
    console_errors: list[tuple[str, str]] = field(default_factory=list)  # (text, location url)

    def guard(self, context: Any) -> None:
        """Block every request that leaves the machine (the test is offline and deterministic) and record it."""

        def route(request_route: Any) -> None:
            url = request_route.request.url
            if _LOCAL_URL.match(url) or url.startswith(("data:", "blob:")):
                request_route.continue_()
            else:
                self.blocked.append(url)
                request_route.abort()

        context.route("**/*", route)
        context.on("page", self.watch)

    def watch(self, page: Any) -> None:
        def on_console(message: Any) -> None:
            if message.type == "error":
                self.console_errors.append((message.text, (message.location or {}).get("url", "")))

        page.on("console", on_console)
        page.on("pageerror", lambda error: self.console_errors.append((f"uncaught: {error}", "")))

    def blocked_hosts(self) -> set[str]:
        return {urlsplit(url).hostname or url for url in self.blocked}

    def unexplained_errors(self) -> list[str]:
        """Console errors not caused by blocking an UNAVOIDABLE_HOSTS request: a blocked resource names its URL;
        a blocked fetch from the wasm names none, so at most one such error per blocked wasm fetch is excused."""
        wasm_fetches = sum(1 for url in self.blocked if urlsplit(url).hostname in UNAVOIDABLE_HOSTS - {
            "fonts.googleapis.com", "fonts.gstatic.com"})
        out = []
        for text, url in self.console_errors:
            if text.startswith("Failed to load resource") and urlsplit(url).hostname in UNAVOIDABLE_HOSTS:
                continue
            if _WASM_FETCH_ERROR.match(text) and wasm_fetches > 0:
                wasm_fetches -= 1
                continue
            out.append(f"{text.splitlines()[0]} ({url})" if url else text.splitlines()[0])
        return out


# -- the Rerun web viewer ---------------------------------------------------------------------------------------------


def viewer_state(page: Any) -> bytes:
    """The Rerun viewer's state (protobuf bytes), empty before the viewer has started."""
    raw = page.evaluate("() => { const s = window._handle && window._handle.viewer_state(); "
                        "return s ? Array.from(s) : []; }")
    return bytes(raw)


def screenshot_rgb(page: Any, region: tuple[int, int, int, int]) -> np.ndarray:
    """(H, W, 3) uint8 RGB of the page region (x, y, width, height) in CSS pixels."""
    x, y, width, height = region
    png = page.screenshot(clip={"x": x, "y": y, "width": width, "height": height}, animations="disabled")
    bgr = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def fraction_near(rgb: np.ndarray, colour: Sequence[int], tolerance: int = 3) -> float:
    """Share of pixels within `tolerance` of `colour` in every channel."""
    close = np.all(np.abs(rgb.astype(np.int16) - np.asarray(colour, np.int16)) <= tolerance, axis=-1)
    return float(close.mean())


def magenta_pixels(rgb: np.ndarray) -> int:
    """Pixels that read as the reference plan's magenta (255, 0, 255), allowing for shading and anti-aliasing."""
    r, g, b = (rgb[..., i].astype(np.int16) for i in range(3))
    return int(np.count_nonzero((r > 190) & (b > 190) & (g < 90)))


def changed_fraction(before: np.ndarray, after: np.ndarray, threshold: int = 40) -> float:
    """Share of pixels whose colour moved by more than `threshold` in some channel."""
    return float((np.abs(before.astype(np.int16) - after.astype(np.int16)).max(axis=-1) > threshold).mean())


def settled_screenshot(page: Any, region: tuple[int, int, int, int], what: str,
                       timeout: float = WAIT_S) -> np.ndarray:
    """A screenshot of `region` once two consecutive ones agree (the viewer has drawn everything it has)."""
    previous = [screenshot_rgb(page, region)]

    def settled() -> list[np.ndarray] | None:
        current = screenshot_rgb(page, region)
        same = changed_fraction(previous[0], current) < 1e-4
        previous[0] = current
        return [current] if same else None

    return wait_for(settled, what, timeout, poll_s=0.5)[0]


# -- the Viser page -------------------------------------------------------------------------------------------------

_ROW_OF_LABEL = """(label) => {
  const tag = Array.from(document.querySelectorAll('label')).find(l => l.innerText.trim() === label);
  if (!tag) return null;
  let row = tag.parentElement;
  while (row && !row.querySelector('input, [role=slider], button')) row = row.parentElement;
  return row;
}"""


def viser_input_value(page: Any, label: str) -> str | None:
    """The value a Viser text/select/number input labelled `label` shows in the DOM."""
    return page.evaluate("""(label) => {
      const tag = Array.from(document.querySelectorAll('label')).find(l => l.innerText.trim() === label);
      const input = tag && document.getElementById(tag.htmlFor);
      return input ? input.value : null;
    }""", label)


def viser_slider_thumb(page: Any, label: str) -> dict[str, float]:
    """The bounding box (CSS px) of the thumb of the Viser slider labelled `label`."""
    box = page.evaluate(f"""(label) => {{
      const row = ({_ROW_OF_LABEL})(label);
      const thumb = row && row.querySelector('[role=slider]');
      if (!thumb) return null;
      thumb.scrollIntoView({{block: 'center'}});
      const r = thumb.getBoundingClientRect();
      return {{x: r.x, y: r.y, width: r.width, height: r.height, value: thumb.getAttribute('aria-valuenow')}};
    }}""", label)
    assert box is not None, f"no slider labelled {label!r} on the Viser page"
    return box


def drag_slider(page: Any, label: str, dx: float) -> float:
    """A real mouse drag of the slider's thumb by `dx` CSS pixels; returns monotonic time at mouse-up."""
    box = viser_slider_thumb(page, label)
    x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(x, y)
    page.mouse.down()
    page.mouse.move(x + dx, y, steps=8)
    page.mouse.up()
    return time.monotonic()


def viser_text(page: Any) -> str:
    return page.evaluate("() => document.body.innerText")


def replan_number(page: Any) -> int:
    """The number of the last re-plan the Viser page's status reports (0 before the first)."""
    found = re.findall(r"re-plan #(\d+)", viser_text(page))
    return max((int(n) for n in found), default=0)
