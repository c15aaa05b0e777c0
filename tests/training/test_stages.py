"""A few optimisation steps of every stage lower its loss; interrupted + resumed training equals uninterrupted."""

from __future__ import annotations

import random

import pytest
import torch

from goalflow_core.model.goalflow import GoalFlowNaviModel, GoalFlowTrajModel
from goalflow_core.training.baselines import EgoStatusMLP
from goalflow_core.training.stages import (
    StageSettings,
    cosine_lr_factor,
    draw_condition_dropout,
    ego_mlp_parameters,
    ego_mlp_step_fn,
    encode_training_set,
    flow_parameters,
    flow_step_fn,
    goal_logits,
    goal_parameters,
    goal_step_fn,
    init_navi_from_traj,
    load_state,
    perception_parameters,
    perception_step_fn,
    run_stage,
    stage_weights,
)
from tests.training.fixtures import tiny_config, tiny_training_set, tiny_vocabulary


@pytest.fixture(scope="module")
def setup():
    cfg = tiny_config()
    data = tiny_training_set(cfg)
    torch.manual_seed(0)
    traj = GoalFlowTrajModel(cfg)
    return cfg, data, traj


def _loss_after(step_fn, steps: int, settings: StageSettings, modules, params, tmp_path, name: str) -> list[float]:
    result = run_stage(name, modules, params, step_fn, 2, settings, tmp_path / f"state_{name}.pt")
    return [row["loss"] for row in result.history]


def _fixed_loss(step_fn) -> float:
    with torch.no_grad():
        torch.manual_seed(123)
        return float(step_fn(torch.arange(2), random.Random(0), torch.Generator().manual_seed(7))[0])


def test_perception_steps_reduce_the_loss(setup, tmp_path) -> None:
    _, data, traj = setup
    step = perception_step_fn(traj, data)
    before = _fixed_loss(step)
    settings = StageSettings(epochs=3, batch_size=2, lr=2e-3)
    _loss_after(step, 3, settings, {"traj": traj}, perception_parameters(traj), tmp_path, "perception")
    assert _fixed_loss(step) < 0.9 * before
    denoiser_grads = [p.grad for p in traj.denoiser.parameters()]
    assert all(g is None for g in denoiser_grads)  # stage 1 never touches the flow modules


def test_flow_goal_and_mlp_steps_reduce_their_losses(setup, tmp_path) -> None:
    cfg, data, traj = setup
    torch.manual_seed(0)
    enc = encode_training_set(traj, data)
    assert enc.env_token.shape == (2, cfg.d_model) and enc.bev_tokens.shape == (2, 64, cfg.d_model)

    flow = flow_step_fn(traj, data, enc)

    def flow_eval() -> float:  # the same noise, t and full conditioning before and after
        with torch.no_grad():
            traj.eval()
            return float(traj.flow_loss(enc.env_token, data.trajectory[:, 7, :2], data.trajectory,
                                        generator=torch.Generator().manual_seed(5))[0])

    before = flow_eval()
    run_stage("flow", {"traj": traj}, flow_parameters(traj), flow, 2, StageSettings(epochs=10, batch_size=2, lr=2e-3),
              tmp_path / "state_flow.pt")
    assert flow_eval() < 0.8 * before

    torch.manual_seed(0)
    navi = GoalFlowNaviModel(cfg, tiny_vocabulary())
    init_navi_from_traj(navi, traj)
    assert not any(p.requires_grad for p in navi._backbone.parameters())
    torch.testing.assert_close(navi._status_encoding.weight, traj._status_encoding.weight)
    goal = goal_step_fn(navi, data, enc)
    before = _fixed_loss(goal)
    run_stage("goal", {"navi": navi}, goal_parameters(navi), goal, 2, StageSettings(epochs=10, batch_size=2, lr=2e-3),
              tmp_path / "state_goal.pt")
    assert _fixed_loss(goal) < 0.85 * before

    mlp = EgoStatusMLP()
    mlp_step = ego_mlp_step_fn(mlp, data)
    before = _fixed_loss(mlp_step)
    run_stage("ego_mlp", {"mlp": mlp}, ego_mlp_parameters(mlp), mlp_step, 2,
              StageSettings(epochs=10, batch_size=2, lr=1e-3), tmp_path / "state_mlp.pt")
    assert _fixed_loss(mlp_step) < 0.7 * before


def test_fast_goal_logits_equal_the_head_forward(setup) -> None:
    cfg, _, traj = setup
    navi = GoalFlowNaviModel(cfg, tiny_vocabulary()).eval()
    bev = torch.randn(3, 64, cfg.d_model)
    status = torch.randn(3, cfg.d_model)
    with torch.no_grad():
        fast = goal_logits(navi, bev, status)
        reference = navi.head(bev, status, navi.vocabulary)
    torch.testing.assert_close(fast[0], reference[0], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(fast[1], reference[1], atol=1e-5, rtol=1e-5)


def test_condition_dropout_draws_each_mode_about_a_third() -> None:
    rng = random.Random(0)
    draws = [draw_condition_dropout(rng).value for _ in range(3000)]
    for mode in ("none", "force", "goal"):
        assert 0.3 < draws.count(mode) / 3000 < 0.37


def test_resume_restores_optimizer_step_and_rng(setup, tmp_path) -> None:
    cfg, data, traj = setup
    enc = encode_training_set(traj, data)
    settings = StageSettings(epochs=2, batch_size=1, save_every_steps=2, lr=1e-3)

    def fresh() -> GoalFlowTrajModel:
        torch.manual_seed(1)
        return GoalFlowTrajModel(cfg)

    straight = fresh()
    full = run_stage("flow", {"traj": straight}, flow_parameters(straight), flow_step_fn(straight, data, enc), 2,
                     settings, tmp_path / "a.pt")
    interrupted = fresh()
    run_stage("flow", {"traj": interrupted}, flow_parameters(interrupted), flow_step_fn(interrupted, data, enc), 2,
              settings, tmp_path / "b.pt", max_steps=3)
    state = load_state(tmp_path / "b.pt")
    assert state["global_step"] == 3 and state["epoch"] == 1 and state["step_in_epoch"] == 1
    assert not state["done"]
    adam_steps = {int(s["step"]) for s in state["optimizer"]["state"].values()}
    assert adam_steps == {3}

    resumed_model = fresh()  # a new process: weights come back from the state file
    resumed = run_stage("flow", {"traj": resumed_model}, flow_parameters(resumed_model),
                        flow_step_fn(resumed_model, data, enc), 2, settings, tmp_path / "b.pt", resume=True)
    assert resumed.resumed_from == 3
    assert [r["loss"] for r in resumed.history] == pytest.approx([r["loss"] for r in full.history], rel=1e-5)
    for a, b in zip(straight.denoiser.parameters(), resumed_model.denoiser.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    assert load_state(tmp_path / "b.pt")["done"]


def test_cosine_schedule_warms_up_then_decays_to_its_floor() -> None:
    factors = [cosine_lr_factor(step, 100, 0.01, warmup_steps=10) for step in range(101)]
    assert factors[0] == pytest.approx(0.1) and factors[9] == pytest.approx(1.0)
    assert all(a >= b for a, b in zip(factors[10:], factors[11:], strict=False))  # non-increasing after warm-up
    assert factors[55] == pytest.approx(0.505, abs=1e-3)  # half-way through the cosine
    assert factors[100] == pytest.approx(0.01)


def test_weight_average_and_cosine_lr_survive_a_resume(setup, tmp_path) -> None:
    """With ema_decay the stage's output weights are the average (not the last iterate), a resumed run reproduces
    an uninterrupted one, average included, and the cosine lr reaches its floor at the last step."""
    cfg, data, traj = setup
    enc = encode_training_set(traj, data)
    settings = StageSettings(epochs=4, batch_size=1, save_every_steps=2, lr=1e-3, lr_schedule="cosine",
                             lr_final_ratio=0.1, ema_decay=0.9)

    def fresh() -> GoalFlowTrajModel:
        torch.manual_seed(1)
        return GoalFlowTrajModel(cfg)

    straight = fresh()
    run_stage("flow", {"traj": straight}, flow_parameters(straight), flow_step_fn(straight, data, enc), 2,
              settings, tmp_path / "a.pt")
    interrupted = fresh()
    run_stage("flow", {"traj": interrupted}, flow_parameters(interrupted), flow_step_fn(interrupted, data, enc), 2,
              settings, tmp_path / "b.pt", max_steps=3)
    resumed = fresh()
    run_stage("flow", {"traj": resumed}, flow_parameters(resumed), flow_step_fn(resumed, data, enc), 2, settings,
              tmp_path / "b.pt", resume=True)
    full, again = load_state(tmp_path / "a.pt"), load_state(tmp_path / "b.pt")
    assert full["optimizer"]["param_groups"][0]["lr"] == pytest.approx(1e-3 * cosine_lr_factor(7, 8, 0.1))
    name = "trajectory_encoder.weight"  # a denoiser weight (the official key names have no prefix)
    averaged, last = stage_weights(full, "traj")[name], full["modules"]["traj"][name]
    assert not torch.allclose(averaged, last)  # the output is the average
    torch.testing.assert_close(stage_weights(again, "traj")[name], averaged, rtol=1e-5, atol=1e-6)
    frozen = "_status_encoding.weight"  # not trained in the flow stage: the average leaves it alone
    torch.testing.assert_close(stage_weights(full, "traj")[frozen], full["modules"]["traj"][frozen])
