"""Stand-in for nuplan/planning/training/preprocessing/utils/agents_preprocessing.py without torch.

navsim/traffic_agents_policies/abstract_traffic_agents_policy.py imports these two names at module level; only
PDMTrafficScorer (scorer: pdm_and_traffic_scorer) calls them, never the pdm_scorer.yaml PDMScorer or the
log-replay / navsim_IDM traffic policies. A call means the stand-in is on a path it does not cover.
"""


def _not_here(name: str) -> None:
    raise NotImplementedError(f"{name}: torch-free stand-in (scripts/navsim_v22_standins); "
                              "not on NAVSIM v2.2's pdm_scorer one-stage path")


def filter_agents(*args, **kwargs):  # noqa: ANN002, ANN003, ANN201
    _not_here("filter_agents")


def extract_and_pad_agent_states(*args, **kwargs):  # noqa: ANN002, ANN003, ANN201
    _not_here("extract_and_pad_agent_states")
