"""The option bundles of `goalflow_viz.cli.options`: declared once, spread by `with_option_bundles` into the same flags
(with their help texts) in every command, and built back into one object per bundle; and the `eval --output` write
path (refused up front, one line on failure)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from goalflow_core.errors import InvalidParameter, OutputError
from goalflow_viz.cli import app
from goalflow_viz.cli.options import (
    DataOptions,
    ModelOptions,
    OptionBundle,
    PlanOptions,
    ScoringOptions,
    TriageScoringOptions,
    WorkerOptions,
    with_option_bundles,
)
from tests.viz.scene_fixture import run_cli

BUNDLES_OF = {  # command -> the bundles it takes whole
    "list": (DataOptions,),
    "scene": (DataOptions, ModelOptions, PlanOptions),
    "record": (WorkerOptions, DataOptions, ModelOptions, PlanOptions),
    "triage": (DataOptions, ModelOptions, PlanOptions, TriageScoringOptions, WorkerOptions),
    "serve": (DataOptions, ModelOptions),
    "eval": (DataOptions, ScoringOptions, WorkerOptions),
    "train": (DataOptions,),
}


def _click_params(command: str) -> dict[str, object]:
    group = typer.main.get_command(app)
    return {p.name: p for p in group.commands[command].params}  # type: ignore[attr-defined]


def _help_of(bundle: type[OptionBundle], name: str) -> str:
    annotation = next(p.annotation for p in bundle.typer_parameters() if p.name == name)
    return annotation.__metadata__[0].help


@pytest.mark.parametrize("command", sorted(BUNDLES_OF))
def test_every_bundle_flag_is_a_command_flag_with_the_bundles_help(command: str) -> None:
    params = _click_params(command)
    for bundle in BUNDLES_OF[command]:
        for field in dataclasses.fields(bundle):
            assert field.name in params, f"{command} lacks {field.name} of {bundle.__name__}"
            assert params[field.name].help == _help_of(bundle, field.name)
            assert params[field.name].default == field.default


def test_the_command_gets_the_bundles_built_from_the_flags(tmp_path: Path) -> None:
    seen = {}

    @with_option_bundles
    def probe(*, token: str = "first", data: DataOptions, model: ModelOptions, plan: PlanOptions) -> None:
        seen.update(token=token, data=data, model=model, plan=plan)

    runner = CliRunner()
    probe_app = typer.Typer(add_completion=False)
    probe_app.command()(probe)
    result = runner.invoke(probe_app, ["--token", "t1", "--data-root", str(tmp_path), "--split", "mini",
                                       "--checkpoint", "a.pt", "--no-cache", "--sigma", "0.2"])
    assert result.exit_code == 0, result.output
    assert seen["token"] == "t1"
    assert seen["data"] == DataOptions(tmp_path, None, "mini")
    assert seen["model"] == ModelOptions("a.pt", no_cache=True)
    assert seen["plan"] == PlanOptions(sigma=0.2)
    assert list(_click_params_of(probe_app)) == [
        "token", "data_root", "maps_root", "split", "checkpoint", "navi_checkpoint", "vocabulary", "trust_checkpoint",
        "cache_dir", "no_cache", "sigma", "steps", "samples", "seed"]


def _click_params_of(typer_app: typer.Typer) -> dict[str, object]:
    return {p.name: p for p in typer.main.get_command(typer_app).params}


def test_model_specs_derive_from_the_model_options(tmp_path: Path) -> None:
    model = ModelOptions("a.pt", tmp_path / "navi.ckpt", tmp_path / "vocab.npy", True, Path("cache"))
    spec = model.spec()
    assert (spec.checkpoint, spec.navi_checkpoint, spec.vocabulary, spec.trust_pickle) == \
        ("a.pt", tmp_path / "navi.ckpt", tmp_path / "vocab.npy", True)
    assert spec.vocabulary_cache_dir == Path("cache").absolute()  # workers share one cache folder
    assert model.with_checkpoint(None) is model
    plan_b = model.with_checkpoint("b.pt").spec()
    assert plan_b == dataclasses.replace(spec, checkpoint="b.pt")
    assert ModelOptions(no_cache=True).spec().vocabulary_cache_dir is None
    with pytest.raises(InvalidParameter, match="--cache-dir and --no-cache"):
        ModelOptions(cache_dir=tmp_path, no_cache=True).spec()


def test_data_specs_and_defaults_from_another_run(tmp_path: Path) -> None:
    data = DataOptions(Path("root"), None, None)
    assert data.spec().data_root == Path("root")
    absolute = data.spec(Path("f.yaml"), ["log_a"], 3, absolute_paths=True)
    assert absolute.data_root == Path("root").absolute() and absolute.filter_yaml == Path("f.yaml").absolute()
    assert (absolute.log_names, absolute.max_scenes, absolute.maps_root) == (("log_a",), 3, None)
    given = {"data_root"}.__contains__
    moved = data.with_defaults(given, data_root=tmp_path, maps_root=tmp_path / "maps", split=None)
    assert moved == DataOptions(Path("root"), tmp_path / "maps", None)  # a given flag and a None default stay


def test_workers_and_scoring_options() -> None:
    assert not WorkerOptions().parallel and WorkerOptions().torch_threads is None
    assert WorkerOptions(workers=2).parallel and WorkerOptions(ray="local").torch_threads == 1
    with pytest.raises(InvalidParameter, match="--workers"):
        WorkerOptions(workers=0).backend()
    scoring = ScoringOptions("v1.0", True)
    assert scoring.description == "v1.0, interpolated"
    assert scoring.config().state_mode == "interpolated" and scoring.config().version == "v1.0"


def test_the_v22_only_flags_reach_the_config_and_refuse_v1() -> None:
    from goalflow_core.metrics import MetricsConfig

    v22 = ScoringOptions("v2.2", human_filter="columns_only", reactive_traffic=True)
    assert v22.config() == MetricsConfig(version="v2.2", human_filter="columns_only", traffic="reactive")
    assert v22.description == "v2.2, lqr_bicycle, human filter columns_only, reactive traffic"
    both = TriageScoringOptions("both", human_filter="off")
    assert both.config() == MetricsConfig(version="v2.2", human_filter="off")
    for flags in ({"reactive_traffic": True}, {"human_filter": "off"}):
        with pytest.raises(InvalidParameter, match="NAVSIM v2.2's"):
            ScoringOptions("v1.1", **flags).config()


def test_reactive_traffic_without_v22_is_one_line(monkeypatch, capsys, small_split) -> None:
    data_root, split, maps_root = small_split
    code, _, err = run_cli(monkeypatch, capsys, "eval", "--data-root", str(data_root), "--maps-root",
                           str(maps_root), "--split", split, "--reactive-traffic")
    assert code != 0 and len(err.strip().splitlines()) == 1 and "--metrics-version v2.2" in err


def test_a_bad_metrics_version_is_one_line_before_anything_loads(monkeypatch, capsys, tmp_path: Path) -> None:
    for command, accepted in (("triage", "v1.1 or v1.0 or v2.2 or both"), ("eval", "v1.1 or v1.0 or v2.2")):
        code, _, err = run_cli(monkeypatch, capsys, command, "--data-root", str(tmp_path / "no-such-root"),
                               "--metrics-version", "v2")
        assert code != 0
        assert err.strip() == f"error: --metrics-version must be {accepted}, got 'v2'"


def test_eval_output_onto_a_folder_is_refused_up_front(monkeypatch, capsys, tmp_path: Path) -> None:
    target = tmp_path / "tables.md"
    target.mkdir()
    code, _, err = run_cli(monkeypatch, capsys, "eval", "--data-root", str(tmp_path / "no-such-root"),
                           "--output", str(target))
    assert code == 10
    assert err.strip().startswith(f"error: --output {target} is a folder")


def test_eval_tables_are_written_whole_and_a_failed_write_is_one_output_error(tmp_path: Path) -> None:
    from goalflow_viz.cli.cmd_eval import write_tables

    path = tmp_path / "out" / "tables.md"
    write_tables(path, "first\n")
    write_tables(path, "second\n")
    assert path.read_text() == "second\n"
    assert [p.name for p in path.parent.iterdir()] == ["tables.md"]  # no temp left behind
    blocker = tmp_path / "notes.txt"
    blocker.write_text("a file, not a folder")
    with pytest.raises(OutputError, match=f"cannot write {blocker / 'tables.md'}"):
        write_tables(blocker / "tables.md", "x\n")
