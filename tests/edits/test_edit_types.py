"""The `--edit` syntax: every edit reads back from its own text, and a bad one is one line with exit code 9."""

from __future__ import annotations

import math

import pytest

from goalflow_core.data.types import DrivingCommand
from goalflow_core.edits.types import (
    CAR_SIZE,
    AddVehicle,
    EditError,
    MoveAgent,
    RemoveAgent,
    SceneEdits,
    SetCommand,
    SetEgoSpeed,
    SetLight,
    ShiftAgent,
    ShiftEgoStart,
    parse_edit,
)

TRACK = "1a2b3c4d5e6f7a8b"


@pytest.mark.parametrize("text, edit", [
    (f"remove={TRACK}", RemoveAgent(TRACK)),
    (f"move={TRACK}:2,-1.5", MoveAgent(TRACK, 2.0, -1.5, 0.0)),
    (f"move={TRACK}:2,-1.5,30", MoveAgent(TRACK, 2.0, -1.5, 30.0)),
    (f"shift={TRACK}:-1.5", ShiftAgent(TRACK, -1.5)),
    ("add=12,3.5,90,4", AddVehicle(12.0, 3.5, math.radians(90.0), 4.0)),
    ("add=12,3.5,0,0,8.5,2.5,3.2", AddVehicle(12.0, 3.5, 0.0, 0.0, (8.5, 2.5, 3.2))),
    ("light=1080:green", SetLight("1080", False)),
    ("light=1080:RED", SetLight("1080", True)),
    ("command=left", SetCommand(DrivingCommand.LEFT)),
    ("ego_speed=7.5", SetEgoSpeed(7.5)),
    ("ego_speed=7.5,-2", SetEgoSpeed(7.5, -2.0)),
    ("ego_start=1,-0.5,5", ShiftEgoStart(1.0, -0.5, 5.0)),
])
def test_each_edit_parses_and_reads_back_from_its_own_text(text: str, edit: object) -> None:
    parsed = parse_edit(text)
    assert parsed == edit
    assert parse_edit(parsed.text) == parsed
    assert parsed.describe()


def test_an_added_car_gets_a_stable_16_hex_track_and_the_demo_car_box() -> None:
    car = parse_edit("add=10,0,0,3")
    assert car.size == CAR_SIZE
    assert car.track == parse_edit("add=10,0,0,3").track != parse_edit("add=10,0,0,4").track
    assert len(car.track) == 16 and int(car.track, 16) >= 0
    assert AddVehicle(1.0, 2.0, 0.0, token=TRACK).track == TRACK


@pytest.mark.parametrize("text, says", [
    ("remove", "KEY=VALUE"),
    ("teleport=abc", "unknown edit 'teleport'"),
    (f"move={TRACK}", "TRACK:VALUES"),
    (f"move={TRACK}:1", "DX,DY"),
    (f"shift={TRACK}:soon", "SECONDS"),
    ("add=1,2,3", "X,Y,YAW_DEG,SPEED"),
    ("add=1,2,3,-4", "SPEED must be >= 0"),
    ("add=1,2,3,4,5", "LENGTH,WIDTH,HEIGHT"),
    ("light=1080:amber", "red or light=CONNECTOR:green"),
    ("command=uturn", "left, straight, right"),
    ("ego_speed=99", "0..60"),
    ("ego_start=nan", "DX,DY"),
])
def test_a_bad_edit_is_one_line_with_exit_code_9(text: str, says: str) -> None:
    with pytest.raises(EditError) as err:
        parse_edit(text)
    message = str(err.value)
    assert says in message and "\n" not in message
    assert err.value.exit_code == 9


def test_scene_edits_keep_their_order_and_texts() -> None:
    edits = SceneEdits.parse([f"remove={TRACK}", "command=right"])
    assert edits.texts() == [f"remove={TRACK}", "command=right"]
    assert bool(edits) and not SceneEdits()
    assert edits.plus(SetEgoSpeed(3.0)).edits[-1] == SetEgoSpeed(3.0) and len(edits) == 2
