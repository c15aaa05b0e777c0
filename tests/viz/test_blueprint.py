"""The default layout, saved as a real blueprint file and read back: what views exist, where they look, in order."""

from __future__ import annotations

import pytest
from rerun.chunk import RrdReader

from goalflow_viz.recording import blueprint, paths


def _read_blueprint(path):
    reader = RrdReader(str(path))
    store = reader.store(store=reader.blueprints()[0])
    views: dict[str, dict] = {}
    containers: dict[str, dict] = {}
    overrides: dict[str, set[str]] = {}
    for chunk in store.stream().to_chunks():
        batch = chunk.to_record_batch()
        row = {n: batch.column(n).to_pylist()[-1] for n in batch.schema.names if ":" in n}
        entity = chunk.entity_path
        parts = entity.strip("/").split("/")
        if parts[0] == "view" and len(parts) == 2:
            views.setdefault(parts[1], {}).update(row)
        elif parts[0] == "view" and parts[2:3] == ["ViewContents"] and "overrides" in parts:
            if row.get("EntityBehavior:visible") == [False]:
                target = "/" + "/".join(parts[parts.index("overrides") + 1 : -1])
                overrides.setdefault(parts[1], set()).add(target)
        elif parts[0] == "view" and parts[2:] == ["ViewContents"]:
            views.setdefault(parts[1], {}).update(row)
        elif parts[0] == "container":
            containers.setdefault(parts[1], {}).update(row)
    return views, containers, overrides


@pytest.fixture(scope="module")
def layout(tmp_path_factory):
    path = tmp_path_factory.mktemp("bp") / "layout.rbl"
    blueprint.build_blueprint().save(paths.APPLICATION_ID, str(path))
    return _read_blueprint(path)


def _name(view: dict) -> str:
    return view["ViewBlueprint:display_name"][0]


def _children(container: dict, views: dict) -> list[str]:
    contents = container["ContainerBlueprint:contents"]
    return [_name(views[c.split("/")[1]]) if c.startswith("view/") else c for c in contents]


def test_camera_grid_is_navsims_3x3_with_the_bev_in_the_middle(layout):
    views, containers, _ = layout
    grids = [c for c in containers.values() if len(c["ContainerBlueprint:contents"]) == 9]
    assert len(grids) == 1
    assert _children(grids[0], views) == ["CAM_L0", "CAM_F0", "CAM_R0", "CAM_L1", "BEV", "CAM_R1",
                                          "CAM_L2", "CAM_B0", "CAM_R2"]
    cameras = {_name(v): v for v in views.values() if _name(v).startswith("CAM_")}
    assert len(cameras) == 8
    for name, view in cameras.items():
        assert view["ViewBlueprint:space_origin"] == [paths.camera(name)]
        query = view["ViewContents:query"]
        # the 3D plan and agents are pulled into every camera, so Rerun projects them through its Pinhole
        assert paths.PLAN_OUTPUT in query and paths.PLAN_SAMPLES in query and paths.AGENT_BOXES in query


def test_score_maps_and_bev_features_are_tabs_each_with_its_own_cloud(layout):
    views, containers, overrides = layout
    tabs = [c for c in containers.values() if c["ContainerBlueprint:container_kind"] == [1]]
    left = next(t for t in tabs if len(t["ContainerBlueprint:contents"]) == 5)
    names = _children(left, views)
    assert names[0] == "Scene 3D / BEV"
    score_views = {_name(v): v for v in views.values() if _name(v).startswith("Goal: ")}
    for kind, title in (("final", "Goal: final score"), ("distance", "Goal: distance score"),
                        ("dac", "Goal: DAC score")):
        query = score_views[title]["ViewContents:query"]
        assert paths.score_map(kind) in query
        assert not any(paths.score_map(other) in query for other in paths.SCORE_MAPS if other != kind)
    legends = {v["ViewBlueprint:space_origin"][0] for v in views.values()}
    for kind in paths.SCORE_MAPS:
        assert paths.legend_bar(kind) in legends and paths.legend_range(kind) in legends
    assert {paths.BEV_FEATURE, paths.BEV_PCA, paths.BEV_SEMANTIC, paths.LIDAR_HISTOGRAM} <= legends
    main_id = next(i for i, v in views.items() if _name(v) == "Scene 3D / BEV")
    assert overrides[main_id] >= {paths.score_map("distance"), paths.score_map("dac")}
    assert paths.score_map("final") not in overrides[main_id]


def test_summary_decision_and_log_views(layout):
    views, _, _ = layout
    origins = {_name(v): v["ViewBlueprint:space_origin"][0] for v in views.values()}
    assert origins["Summary"] == paths.SUMMARY
    assert origins["Decision"] == paths.PLAN_DECISION
    assert origins["Log"] == paths.LOG
    assert "Why it failed" not in origins  # no metrics in this recording


def test_absent_cameras_leave_a_placeholder_cell(tmp_path):
    path = tmp_path / "partial.rbl"
    blueprint.build_blueprint(("CAM_F0",)).save(paths.APPLICATION_ID, str(path))
    views, containers, _ = _read_blueprint(path)
    grid = next(c for c in containers.values() if len(c["ContainerBlueprint:contents"]) == 9)
    cells = _children(grid, views)
    assert cells[1] == "CAM_F0" and cells[0] == "CAM_L0 (absent)" and cells[4] == "BEV"


def test_outcome_groups_replace_the_plain_samples_in_the_main_view(tmp_path):
    path = tmp_path / "outcomes.rbl"
    blueprint.build_blueprint(samples_by_outcome=True).save(paths.APPLICATION_ID, str(path))
    views, _, overrides = _read_blueprint(path)
    main_id = next(i for i, v in views.items() if _name(v) == "Scene 3D / BEV")
    assert paths.PLAN_SAMPLES in overrides[main_id]
    assert not any(paths.PLAN_OUTCOMES in o for o in overrides[main_id])
    origins = {_name(v): v["ViewBlueprint:space_origin"][0] for v in views.values()}
    assert origins["Why it failed"] == paths.METRICS_WHY_FAILED


def test_interactive_layout_adds_the_replan_views(tmp_path):
    from goalflow_viz.recording.blueprint import interactive_blueprint

    path = tmp_path / "interactive.rbl"
    interactive_blueprint(("CAM_F0",)).save(paths.APPLICATION_ID, str(path))
    views, _, _ = _read_blueprint(path)
    origins = {_name(v): v["ViewBlueprint:space_origin"][0] for v in views.values()}
    assert origins["Noise σ"] == paths.REPLAN_PARAMS and origins["Latency (ms)"] == paths.REPLAN_LATENCY
    assert origins["Re-plan"] == paths.REPLAN_SUMMARY and origins["Why it failed"] == paths.METRICS_WHY_FAILED
    assert origins["Output metrics"] == paths.trajectory_metric("output", "pdms").rsplit("/", 1)[0]
    assert origins["Summary"] == paths.SUMMARY  # the batch layout is the first tab


def test_interactive_layout_is_named_scene_follows_the_newest_replan_and_plots_parameters_by_scale(tmp_path):
    from goalflow_core.model.plan_limits import param_scalars
    from goalflow_core.model.types import PlanParams

    path = tmp_path / "interactive.rbl"
    blueprint.interactive_blueprint(("CAM_F0",)).save(paths.APPLICATION_ID, str(path))
    views, containers, _ = _read_blueprint(path)
    tabs = [c for c in containers.values() if c.get("ContainerBlueprint:active_tab")
            and any(child.startswith("container/") for child in c["ContainerBlueprint:contents"])
            and len(c["ContainerBlueprint:contents"]) == 2]
    titles = [containers[child.split("/")[1]].get("ContainerBlueprint:display_name") for child in
              tabs[0]["ContainerBlueprint:contents"]]
    assert titles == [[blueprint.SCENE_TAB_TITLE], ["Re-plans"]]
    reader = RrdReader(str(path))
    panel = [chunk.to_record_batch() for chunk in reader.store(store=reader.blueprints()[0]).stream().to_chunks()
             if chunk.entity_path == "/time_panel"]
    columns = {name: batch.column(name).to_pylist()[-1] for batch in panel for name in batch.schema.names
               if name.startswith("TimePanelBlueprint:")}
    assert columns["TimePanelBlueprint:timeline"] == [paths.TIMELINE_REPLAN]
    assert columns["TimePanelBlueprint:play_state"] == [3]  # PlayState.Following
    # Every parameter series is in exactly one plot, and sigma has an axis of its own.
    queries = {_name(v): v["ViewContents:query"] for v in views.values()
               if v["ViewBlueprint:class_identifier"] == ["TimeSeries"] and v["ViewBlueprint:space_origin"]
               == [paths.REPLAN_PARAMS]}
    assert queries["Noise σ"] == [paths.replan_param("sigma")]
    named = [p for title, query in queries.items() if title != "Other parameters" for p in query]
    assert len(named) == len(set(named))
    other = queries["Other parameters"]
    for field in param_scalars(PlanParams(goal_override_xy=(1.0, 2.0))):
        assert paths.replan_param(field) in named or f"- {paths.replan_param(field)}" not in other
    assert f"+ {paths.REPLAN_PARAMS}/**" in other


def test_camera_views_show_output_chosen_shadow_and_reference_and_hide_the_samples(layout):
    views, _, overrides = layout
    cameras = {view_id: v for view_id, v in views.items() if _name(v).startswith("CAM_")}
    for view_id, view in cameras.items():
        query = view["ViewContents:query"]
        for path in (paths.PLAN_OUTPUT, paths.PLAN_CHOSEN, paths.PLAN_SHADOW, f"{paths.PLAN_REFERENCE}/**"):
            assert path in query
        assert paths.PLAN_SAMPLES in query  # one toggle away ...
        assert overrides[view_id] == {paths.PLAN_SAMPLES}  # ... hidden at open
