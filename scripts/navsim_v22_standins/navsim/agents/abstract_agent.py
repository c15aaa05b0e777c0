"""Stand-in for navsim/agents/abstract_agent.py (v2.2) without torch / pytorch_lightning.

run_pdm_score_one_stage.py imports AbstractAgent for a type annotation; the harness also builds NAVSIM's
HumanAgent and ConstantVelocityAgent (subclasses) to check its trajectory rules, which needs only the constructor
below. Anything that uses an agent as a torch module (parameters, forward, training) fails.
"""


class AbstractAgent:
    """Name-only stand-in of NAVSIM's AbstractAgent (the real one is a torch.nn.Module)."""

    requires_scene = False

    def __init__(self, trajectory_sampling, requires_scene: bool = False):  # noqa: ANN001 - mirrors the real one
        self.requires_scene = requires_scene
        self._trajectory_sampling = trajectory_sampling
