"""What the browser tests need besides Playwright itself: the system Chromium, the served command as a subprocess
with its printed URLs, an offline network guard with a record of what the pages tried to reach, and readers for
the two pages (the Rerun web viewer's canvas and state, the Viser page's DOM).

The Rerun viewer is one WebGL canvas (egui). What its widgets say (view titles and where they sit, tab buttons, the
text of markdown and log views) is read from its AccessKit tree, which `window._handle.inspect()` answers for an
egui_inspection `GetTree` request (MessagePack); which layout is active from `window._handle.viewer_state()`
(protobuf bytes that carry the active recording, timeline and the names of the views in use); what a 3D view draws
from screenshots of the region the tree gives for it. Reading the tree costs no frame of SwiftShader drawing, a
screenshot of a busy viewer costs seconds on 2 loaded cores, so the tests read the tree wherever text will do.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import struct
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
_REPO = Path(__file__).resolve().parents[2]  # the served command runs here (`python -m tests.browser...`)
_LOCAL_URL = re.compile(r"^(https?|wss?)://(127\.0\.0\.1|localhost|\[::1\])(:\d+)?(/|$)")


def find_chromium() -> str | None:
    """The system Chromium ($GOALFLOW_CHROMIUM, Debian's /usr/bin/chromium, or chromium on PATH)."""
    for candidate in (os.environ.get("GOALFLOW_CHROMIUM"), "/usr/bin/chromium", shutil.which("chromium"),
                      shutil.which("chromium-browser")):
        if candidate and Path(candidate).is_file() and os.access(candidate, os.X_OK):
            return candidate
    return None


# GOALFLOW_BROWSER_TRACE=1: print how long each wait took (where the suite's minutes go on a given machine).
_TRACE = os.environ.get("GOALFLOW_BROWSER_TRACE") == "1"


def wait_for(condition: Callable[[], Any], what: str, timeout: float = WAIT_S, poll_s: float = 0.2) -> Any:
    """The first truthy value of `condition()`; AssertionError naming `what` after `timeout` seconds."""
    start = time.monotonic()
    deadline = start + timeout
    while True:
        value = condition()
        if value:
            if _TRACE:
                print(f"[browser] {time.monotonic() - start:6.1f} s  {what}", flush=True)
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


def start_served(arguments: Sequence[str], timeout: float = WAIT_S,
                 provisional_samples: int | None = None) -> ServedCommand:
    """Run `goalflow-viz ARGUMENTS` on free ports and wait for both printed URLs. `provisional_samples` K: the
    session shows every re-plan in two stages, K samples first (`--provisional-samples K`)."""
    stages = [] if provisional_samples is None else ["--provisional-samples", str(provisional_samples)]
    command = [str(Path(sys.executable).with_name("goalflow-viz")), *arguments, *stages,
               "--port" if arguments[0] == "serve" else "--viser-port", "0", "--grpc-port", "0", "--web-port", "0"]
    process = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                               text=True, bufsize=1, cwd=_REPO)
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


# -- the Rerun viewer's widget tree (egui_inspection over `WebHandle.inspect`) ---------------------------------------

# egui_inspection's `Request::GetTree` as rmp-serde writes a unit variant: its name as a MessagePack string.
_GET_TREE = bytes([0xA0 | len(b"GetTree")]) + b"GetTree"


def unpack_msgpack(data: bytes) -> Any:
    """Decode one MessagePack value (the subset rmp-serde writes: no extension types). Small and local, so the
    browser tests need no MessagePack package beyond the `test` extra."""
    value, end = _unpack(data, 0)
    if end != len(data):
        raise ValueError(f"{len(data) - end} bytes after the MessagePack value")
    return value


_FIXED = {0xCA: ">f", 0xCB: ">d", 0xCC: ">B", 0xCD: ">H", 0xCE: ">I", 0xCF: ">Q", 0xD0: ">b", 0xD1: ">h",
          0xD2: ">i", 0xD3: ">q"}
_LENGTH = {0xC4: ">B", 0xC5: ">H", 0xC6: ">I", 0xD9: ">B", 0xDA: ">H", 0xDB: ">I", 0xDC: ">H", 0xDD: ">I",
           0xDE: ">H", 0xDF: ">I"}


def _unpack(data: bytes, at: int) -> tuple[Any, int]:
    tag = data[at]
    at += 1
    if tag <= 0x7F:
        return tag, at
    if tag >= 0xE0:
        return tag - 0x100, at
    if 0x80 <= tag <= 0x8F:  # fixmap, fixarray, fixstr: the length is in the tag
        kind, count = "map", tag & 0x0F
    elif 0x90 <= tag <= 0x9F:
        kind, count = "array", tag & 0x0F
    elif 0xA0 <= tag <= 0xBF:
        kind, count = "str", tag & 0x1F
    elif tag in (0xC0, 0xC2, 0xC3):
        return {0xC0: None, 0xC2: False, 0xC3: True}[tag], at
    elif tag in _FIXED:
        fmt = _FIXED[tag]
        return struct.unpack_from(fmt, data, at)[0], at + struct.calcsize(fmt)
    elif tag in _LENGTH:
        fmt = _LENGTH[tag]
        count, at = struct.unpack_from(fmt, data, at)[0], at + struct.calcsize(fmt)
        kind = "bin" if tag <= 0xC6 else "str" if tag <= 0xDB else "array" if tag <= 0xDD else "map"
    else:
        raise ValueError(f"MessagePack type 0x{tag:02x} is not decoded here")
    if kind in ("str", "bin"):
        raw = data[at:at + count]
        return (raw.decode("utf-8") if kind == "str" else bytes(raw)), at + count
    items = []
    for _ in range(count * (2 if kind == "map" else 1)):
        item, at = _unpack(data, at)
        items.append(item)
    if kind == "array":
        return items, at
    return {_hashable(k): v for k, v in zip(items[::2], items[1::2], strict=True)}, at


def _hashable(key: Any) -> Any:
    return tuple(key) if isinstance(key, list) else key


@dataclass(frozen=True)
class UiNode:
    """One node of the viewer's AccessKit tree: its role, its text (label or value, "" when none) and its bounds
    (x, y, width, height in CSS px; None when egui gave none)."""

    role: str
    text: str
    bounds: tuple[float, float, float, float] | None

    def centre(self) -> tuple[float, float]:
        assert self.bounds is not None, f"{self.role} {self.text!r} has no bounds"
        x, y, width, height = self.bounds
        return x + width / 2, y + height / 2


def rerun_ui(page: Any) -> list[UiNode]:
    """The Rerun viewer's widgets as egui built them in its last frame; [] before the viewer has started."""
    raw = page.evaluate("""async (request) => {
      const handle = window._handle;
      if (!handle || !handle.inspect) return null;
      return {tree: Array.from(await handle.inspect(new Uint8Array(request))), dpr: window.devicePixelRatio};
    }""", list(_GET_TREE))
    if not raw:
        return []
    response = unpack_msgpack(bytes(raw["tree"]))
    if not isinstance(response, dict) or "Tree" not in response:
        raise AssertionError(f"the viewer answered GetTree with {str(response)[:200]}")
    _step, pixels_per_point, update = response["Tree"]
    if update is None:  # AccessKit has not produced a tree yet
        return []
    scale = float(pixels_per_point) / float(raw["dpr"] or 1.0)  # AccessKit bounds are in egui points
    nodes = []
    for _id, node in update[0]:
        props = node[-1] if isinstance(node[-1], dict) else {}
        text = next((props[k] for k in ("label", "value") if isinstance(props.get(k), str)), "")
        box = props.get("bounds")
        bounds = None if box is None else (box[0] * scale, box[1] * scale, (box[2] - box[0]) * scale,
                                           (box[3] - box[1]) * scale)
        nodes.append(UiNode(str(node[0]), text, bounds))
    return nodes


def rerun_texts(page: Any) -> list[str]:
    """Every non-empty text the viewer shows (markdown is split into one node per styled run)."""
    return [node.text for node in rerun_ui(page) if node.text.strip()]


def rerun_view_region(page: Any, name: str, inset: int = 4) -> tuple[int, int, int, int] | None:
    """The region (x, y, width, height; CSS px) of the view titled `name` below its title bar, or None while no such
    view is shown. The view's pane spans title and content; its tab / title button marks where the content starts."""
    nodes = rerun_ui(page)
    pane = next((n for n in nodes if n.role == "pane" and n.text == name and n.bounds), None)
    if pane is None or pane.bounds is None:
        return None
    x, y, width, height = pane.bounds
    titles = [n.bounds for n in nodes if n.role == "button" and n.text == name and n.bounds
              and x - 1 <= n.bounds[0] <= x + width and y - 1 <= n.bounds[1] <= y + height]
    top = max([y, *(b[1] + b[3] for b in titles)])
    region = (round(x) + inset, round(top) + inset, round(width) - 2 * inset, round(y + height - top) - 2 * inset)
    return region if region[2] > 0 and region[3] > 0 else None


def click_rerun_button(page: Any, label: str) -> None:
    """A real mouse click on the viewer's button (e.g. a tab) labelled `label`."""
    button = wait_for(lambda: next((n for n in rerun_ui(page) if n.role == "button" and n.text == label
                                    and n.bounds), None), f"the Rerun viewer's {label!r} button")
    page.mouse.click(*button.centre())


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
