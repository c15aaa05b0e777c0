"""NAVSIM's SceneFilter and scene windowing (navsim_format.md §2.1-2.2; [G] navsim/common/dataloader.py L14-65).

A log of F frames is cut into windows frames[i : i + num_frames] for i in range(0, F, frame_interval); windows shorter
than num_frames are dropped, and (has_route) so are windows whose current frame (index num_history_frames - 1) has no
roadblock ids. The scene token is the current frame's token.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from goalflow_core.errors import InvalidParameter, MissingFileError

# Keys of NAVSIM v2's SceneFilter that only concern synthetic scenes; accepted in YAMLs and ignored.
_IGNORED_YAML_KEYS = frozenset({
    "_target_", "_convert_", "include_synthetic_scenes", "all_mapping", "synthetic_scene_tokens",
    "reactive_synthetic_initial_tokens", "non_reactive_synthetic_initial_tokens", "synthetic_sensor_path",
    "synthetic_scenes_path", "defaults",
})


@dataclass(frozen=True)
class SceneFilter:
    """Which scenes a split yields (NAVSIM v1.0 SceneFilter fields and defaults).

    Attributes:
        num_history_frames: frames up to and including the current one.
        num_future_frames: frames after the current one.
        frame_interval: stride between window starts; None -> num_frames (non-overlapping windows).
        has_route: drop windows whose current frame has no roadblock ids.
        max_scenes: stop after this many scenes (logs in sorted name order; NAVSIM uses directory order).
        log_names: keep only these logs (pickle stems); None = all.
        tokens: keep only scenes whose token is listed; None = all.
    """

    num_history_frames: int = 4
    num_future_frames: int = 10
    frame_interval: int | None = None
    has_route: bool = True
    max_scenes: int | None = None
    log_names: tuple[str, ...] | None = None
    tokens: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        if self.num_history_frames < 1:
            raise InvalidParameter(f"num_history_frames must be >= 1, got {self.num_history_frames}")
        if self.num_future_frames < 0:
            raise InvalidParameter(f"num_future_frames must be >= 0, got {self.num_future_frames}")
        if self.frame_interval is not None and self.frame_interval < 1:
            raise InvalidParameter(f"frame_interval must be >= 1 or null, got {self.frame_interval}")
        if self.max_scenes is not None and self.max_scenes < 0:
            raise InvalidParameter(f"max_scenes must be >= 0 or null, got {self.max_scenes}")
        if self.log_names is not None:
            object.__setattr__(self, "log_names", tuple(str(n).removesuffix(".pkl") for n in self.log_names))
        if self.tokens is not None:
            object.__setattr__(self, "tokens", tuple(str(t) for t in self.tokens))

    @property
    def num_frames(self) -> int:
        return self.num_history_frames + self.num_future_frames

    @property
    def stride(self) -> int:
        return self.num_frames if self.frame_interval is None else self.frame_interval

    @classmethod
    def from_mapping(cls, content: dict[str, Any], source: str = "<mapping>") -> SceneFilter:
        """Build from a NAVSIM scene-filter mapping; a Hydra split file's nested `scene_filter:` is accepted too."""
        if isinstance(content.get("scene_filter"), dict):
            content = content["scene_filter"]
        known = {f.name for f in fields(cls)}
        unknown = sorted(k for k in content if k not in known and k not in _IGNORED_YAML_KEYS)
        if "num_frames" in unknown and "num_future_frames" in content:
            unknown.remove("num_frames")  # some configs restate num_frames = hist + fut
        if unknown:
            raise InvalidParameter(f"scene filter {source}: unknown keys {unknown}; expected {sorted(known)}")
        kwargs: dict[str, Any] = {}
        for key in known:
            if key not in content or content[key] is None:
                continue
            value = content[key]
            if key in ("log_names", "tokens"):
                if not isinstance(value, list | tuple):
                    raise InvalidParameter(f"scene filter {source}: {key} must be a list or null")
                value = tuple(str(v) for v in value)
            elif key == "has_route":
                value = bool(value)
            else:
                try:
                    value = int(value)
                except (TypeError, ValueError) as exc:
                    raise InvalidParameter(f"scene filter {source}: {key} must be an integer, got {value!r}") from exc
            kwargs[key] = value
        return cls(**kwargs)

    @classmethod
    def from_yaml(cls, path: Path) -> SceneFilter:
        """Read a NAVSIM scene-filter YAML (e.g. navtest.yaml: `_target_`, num_*_frames, log_names:, tokens:)."""
        import yaml

        path = Path(path)
        if not path.is_file():
            raise MissingFileError(f"scene filter {path} does not exist")
        try:
            content = yaml.safe_load(path.read_text(encoding="utf-8"))
        except yaml.YAMLError as exc:
            raise InvalidParameter(f"scene filter {path} is not valid YAML: {str(exc).splitlines()[0]}") from exc
        if content is None:
            content = {}
        if not isinstance(content, dict):
            raise InvalidParameter(f"scene filter {path} must be a mapping of SceneFilter fields")
        return cls.from_mapping(content, str(path))


@dataclass(frozen=True)
class SceneWindow:
    """One scene cut from a log.

    Attributes:
        token: the current frame's token.
        log_name: the log.
        start: index of the window's first frame in the log's frame list.
        current: index of the current frame in the log (start + num_history_frames - 1).
        num_frames: window length.
    """

    token: str
    log_name: str
    start: int
    current: int
    num_frames: int


def cut_windows(
    log_name: str,
    frame_tokens: Sequence[str],
    frame_has_route: Sequence[bool],
    scene_filter: SceneFilter,
) -> list[SceneWindow]:
    """NAVSIM's split_list + filter for one log (pure). `tokens` and `max_scenes` are applied by `filter_scenes`."""
    num_frames = scene_filter.num_frames
    current_offset = scene_filter.num_history_frames - 1
    windows = []
    for start in range(0, len(frame_tokens), scene_filter.stride):
        if len(frame_tokens) - start < num_frames:
            continue
        current = start + current_offset
        if scene_filter.has_route and not frame_has_route[current]:
            continue
        windows.append(SceneWindow(frame_tokens[current], log_name, start, current, num_frames))
    return windows


def filter_scenes(
    logs: Iterable[tuple[str, Sequence[str], Sequence[bool]]],
    scene_filter: SceneFilter,
) -> list[SceneWindow]:
    """All scenes of `logs` ((log_name, frame tokens, has-route flags) in iteration order) under `scene_filter`.

    Like NAVSIM: log_names filters logs, tokens filters scenes, a later window with an already seen token replaces
    the earlier one (NAVSIM builds a dict), and max_scenes stops once that many scenes are collected.
    """
    wanted_logs = set(scene_filter.log_names) if scene_filter.log_names is not None else None
    wanted_tokens = set(scene_filter.tokens) if scene_filter.tokens is not None else None
    scenes: dict[str, SceneWindow] = {}
    if scene_filter.max_scenes == 0:
        return []
    for log_name, tokens, has_route in logs:
        if wanted_logs is not None and log_name not in wanted_logs:
            continue
        for window in cut_windows(log_name, tokens, has_route, scene_filter):
            if wanted_tokens is not None and window.token not in wanted_tokens:
                continue
            scenes[window.token] = window
            if scene_filter.max_scenes is not None and len(scenes) >= scene_filter.max_scenes:
                return list(scenes.values())
    return list(scenes.values())
