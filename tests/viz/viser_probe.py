"""A minimal Viser client speaking the real websocket protocol: read the page's controls, click, drag, set values.

Used by `scripts/check_viser_page` and the interactive tests to check a served page the way a browser sees it.
Wire format (viser 1.1 `infra/_infra.py`): server -> client frames are
`[u64 inner len][u64 zstd len][zstd msgpack {"messages": [...]}][binary buffers]`; client -> server frames are
plain msgpack of one message dict. A client counts as connected (and gets click events) after its first
`ViewerCameraMessage`, so `connect` sends one.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import msgspec
import viser
import websockets
import websockets.sync.client
import zstandard
from viser import _messages

GUI_INPUT_TYPES = (
    "GuiSliderMessage", "GuiNumberMessage", "GuiCheckboxMessage", "GuiDropdownMessage", "GuiVector2Message",
    "GuiTextMessage", "GuiButtonMessage",
)


def decode_frame(raw: bytes) -> list[dict[str, Any]]:
    """The message dicts of one server -> client websocket frame (binary buffers are not resolved)."""
    inner_len = int.from_bytes(raw[:8], "little")
    compressed_len = int.from_bytes(raw[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(raw[16 : 16 + compressed_len], max_output_size=inner_len)
    return list(msgspec.msgpack.decode(inner)["messages"])


def encode_message(message: _messages.Message) -> bytes:
    return msgspec.msgpack.encode(message.as_serializable_dict([]))


@dataclass
class PageState:
    """What a client has received so far: GUI components by label, and every message in arrival order."""

    messages: list[dict[str, Any]] = field(default_factory=list)

    def add(self, frame: list[dict[str, Any]]) -> None:
        self.messages.extend(frame)

    def components(self, kind: str | None = None) -> dict[str, dict[str, Any]]:
        """label -> the latest creation message of each GUI component (of message type `kind` if given)."""
        out = {}
        for msg in self.messages:
            is_component = msg.get("type", "").startswith("Gui") and "label" in msg.get("props", {})
            if is_component and (kind is None or msg["type"] == kind):
                out[msg["props"]["label"]] = msg
        return out

    def value_of(self, label: str) -> Any:
        """The latest value the server sent for the component labelled `label` (creation or update)."""
        comp = self.components()[label]
        value = comp.get("value")
        for msg in self.messages:
            if msg.get("type") == "GuiUpdateMessage" and msg.get("uuid") == comp["uuid"] and "value" in msg["updates"]:
                value = msg["updates"]["value"]
        return value

    def markdown(self) -> list[str]:
        """Current content of every markdown component (with later updates applied)."""
        contents: dict[str, str] = {}
        for msg in self.messages:
            if msg.get("type") == "GuiMarkdownMessage":
                contents[msg["uuid"]] = msg["props"].get("_markdown", msg["props"].get("content", ""))
            elif msg.get("type") == "GuiUpdateMessage" and msg.get("uuid") in contents:
                updates = msg["updates"]
                if "_markdown" in updates or "content" in updates:
                    contents[msg["uuid"]] = updates.get("_markdown", updates.get("content"))
        return list(contents.values())

    def scene_nodes(self) -> set[str]:
        return {m["name"] for m in self.messages if m.get("type", "").endswith("Message") and "name" in m
                and not m["type"].startswith("Gui")}


class ViserProbe:
    """A synchronous websocket client of one Viser server."""

    def __init__(self, url: str) -> None:
        self.url = url.replace("http://", "ws://").replace("https://", "wss://")
        self.state = PageState()
        self._ws: websockets.sync.client.ClientConnection | None = None

    def connect(self, timeout: float = 10.0) -> ViserProbe:
        self._ws = websockets.sync.client.connect(
            self.url, subprotocols=[f"viser-v{viser.__version__}"], max_size=None, open_timeout=timeout
        )
        self.send(_messages.ViewerCameraMessage(
            wxyz=(1.0, 0.0, 0.0, 0.0), position=(-20.0, 0.0, 30.0), fov=1.0, near=0.01, far=1000.0,
            image_height=720, image_width=1280, look_at=(10.0, 0.0, 0.0), up_direction=(0.0, 0.0, 1.0),
        ))
        self.receive_until(lambda s: any(m.get("type") == "ReplayDoneMessage" for m in s.messages), timeout)
        return self

    def close(self) -> None:
        if self._ws is not None:
            self._ws.close()
            self._ws = None

    def send(self, message: _messages.Message) -> None:
        assert self._ws is not None, "connect() first"
        self._ws.send(encode_message(message))

    def receive_until(self, done: Any, timeout: float = 10.0) -> bool:
        """Read frames until `done(state)` is true (True) or `timeout` passes (False)."""
        assert self._ws is not None, "connect() first"
        deadline = time.monotonic() + timeout
        while not done(self.state):
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            try:
                raw = self._ws.recv(timeout=min(remaining, 0.2))
            except TimeoutError:
                continue
            if isinstance(raw, bytes):
                self.state.add(decode_frame(raw))
        return True

    def drain(self, seconds: float = 0.3) -> None:
        """Read whatever arrives during `seconds`."""
        self.receive_until(lambda _s: False, timeout=seconds)

    # -- user actions

    def set_value(self, label: str, value: Any) -> None:
        """Change a GUI input as the browser does (the server runs the callbacks on its thread pool)."""
        comp = self.state.components()[label]
        self.send(_messages.GuiUpdateMessage(comp["uuid"], {"value": value}))

    def click_button(self, label: str) -> None:
        self.set_value(label, True)

    def click_scene(self, ray_origin: Sequence[float], ray_direction: Sequence[float]) -> None:
        """A click in the 3D view along the given world ray."""
        self.send(_messages.ScenePointerMessage(
            event_type="click", ray_origin=tuple(float(v) for v in ray_origin),  # type: ignore[arg-type]
            ray_direction=tuple(float(v) for v in ray_direction),  # type: ignore[arg-type]
            screen_pos=((0.5, 0.5),), modifier=None,
        ))

    def drag_transform(self, name: str, position: Sequence[float]) -> None:
        """One pose update of the transform-controls gizmo `name` (what a drag streams)."""
        self.send(_messages.TransformControlsUpdateMessage(
            name=name, wxyz=(1.0, 0.0, 0.0, 0.0), position=tuple(float(v) for v in position),  # type: ignore[arg-type]
        ))


@contextmanager
def probe(url: str, timeout: float = 10.0) -> Iterator[ViserProbe]:
    client = ViserProbe(url).connect(timeout)
    try:
        yield client
    finally:
        client.close()

