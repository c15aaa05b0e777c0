"""How long a re-plan will take, and how many samples a provisional result should hold.

A plan's cost is its denoiser calls: each flow that is not already in a `FlowCache` runs `steps` calls over
`samples` rows of 14 tokens. The cost per row-call is a FLOP count divided by a throughput; the throughput starts from
a prior for the device and is then measured from the planner's own flows (`PlanCostModel.observe`), so after the first
uncached plan the estimate is this machine's, under its current load.

Rule (interactive viewers): when a plan would take more than `PROGRESSIVE_THRESHOLD_MS`, show first the plan of the
first K samples of the same seeded noise, K the largest multiple of `SAMPLE_STEP` whose estimated cost is within
`PROVISIONAL_TARGET_MS` (at least `MIN_PROVISIONAL_SAMPLES`, at most a quarter of the samples), then the full plan.

The figures come from the page's target: the first visible update of a re-plan within 50 ms. The provisional plan
is scored and drawn before it shows (about 10-20 ms on 2 cores), so the threshold leaves that room, and the target
keeps K small: at 8 rows a denoiser call costs mostly its fixed per-call work, so a larger K adds latency and
little of the full plan's shape (`benchmarks/bench_replan.py --provisional-samples K` measures both).
"""

from __future__ import annotations

from dataclasses import dataclass

from goalflow_core.model.flow.normalization import NUM_TRAJECTORY_TOKENS

FIRST_VISIBLE_TARGET_MS = 50.0  # a re-plan's first update on the page
PROGRESSIVE_THRESHOLD_MS = 35.0  # a plan above this is shown in two stages
PROVISIONAL_TARGET_MS = 12.0  # what the provisional stage's denoiser calls aim to cost
MIN_PROVISIONAL_SAMPLES = 8
SAMPLE_STEP = 8
NUM_CONDITION_TOKENS = 2
# priors before any measurement, GFLOP/s: 2 AVX2 cores run the D = 1024 denoiser at ~120-240 GFLOP/s when quiet
PRIOR_CPU_GFLOPS_PER_THREAD = 60.0
PRIOR_CUDA_GFLOPS = 20_000.0
MEASUREMENT_WEIGHT = 0.5  # weight of a new measurement against the running estimate


def denoiser_flops_per_row(d_model: int, num_layers: int, ffn_dim: int) -> float:
    """FLOPs of one denoiser call for one sample (12 trajectory + 2 condition tokens): per layer and token the q/k/v
    and output projections (8 D^2), the FFN (4 D F) and attention over 14 tokens (4 L D), plus the time projection
    Linear(2D -> D) (4 D^2) per token."""
    tokens = NUM_TRAJECTORY_TOKENS + NUM_CONDITION_TOKENS
    per_token = num_layers * (8 * d_model**2 + 4 * d_model * ffn_dim + 4 * tokens * d_model) + 4 * d_model**2
    return float(tokens * per_token)


@dataclass(frozen=True)
class PlanCostEstimate:
    """Attributes:
    full_ms: estimated milliseconds of the denoiser calls of `plan(params)` (flows found in the cache cost 0).
    flows_to_run: how many flows (conditioned, shadow) the plan must integrate: 0, 1 or 2.
    ms_per_sample: estimated milliseconds per sample over those flows.
    measured: whether the throughput comes from this planner's own flows (else the device prior).
    provisional_samples: K for a provisional first stage, or None when a plain plan is fast enough.
    provisional_ms: the estimated cost of that stage, or None.
    """

    full_ms: float
    flows_to_run: int
    ms_per_sample: float
    measured: bool
    provisional_samples: int | None
    provisional_ms: float | None

    @property
    def progressive(self) -> bool:
        return self.provisional_samples is not None


def provisional_sample_count(
    samples: int, ms_per_sample: float, full_ms: float,
    threshold_ms: float = PROGRESSIVE_THRESHOLD_MS, target_ms: float = PROVISIONAL_TARGET_MS,
) -> int | None:
    """K for the rule in the module docstring, or None (plan at once: fast enough, or too few samples to split)."""
    if full_ms <= threshold_ms or ms_per_sample <= 0:
        return None
    largest = (samples // 4) // SAMPLE_STEP * SAMPLE_STEP
    if largest < MIN_PROVISIONAL_SAMPLES:
        return None
    fits = int(target_ms / ms_per_sample) // SAMPLE_STEP * SAMPLE_STEP
    return max(MIN_PROVISIONAL_SAMPLES, min(fits, largest))


class PlanCostModel:
    """Throughput of one planner's denoiser, from a prior and then from its own timed flows.

    Args:
        flops_per_row: `denoiser_flops_per_row` of the planner's model.
        prior_gflops: the throughput assumed before the first measurement.
    """

    def __init__(self, flops_per_row: float, prior_gflops: float) -> None:
        self.flops_per_row = flops_per_row
        self.gflops = prior_gflops
        self.measured = False

    @classmethod
    def for_device(cls, flops_per_row: float, device_type: str, threads: int) -> PlanCostModel:
        prior = PRIOR_CUDA_GFLOPS if device_type == "cuda" else PRIOR_CPU_GFLOPS_PER_THREAD * max(threads, 1)
        return cls(flops_per_row, prior)

    def ms_per_row_call(self) -> float:
        return self.flops_per_row / (self.gflops * 1e6)

    def observe(self, rows: int, calls: int, elapsed_ms: float) -> None:
        """Fold in one timed flow of `calls` denoiser calls over `rows` samples."""
        if rows <= 0 or calls <= 0 or elapsed_ms <= 0:
            return
        gflops = rows * calls * self.flops_per_row / (elapsed_ms * 1e6)
        self.gflops = gflops if not self.measured else (1 - MEASUREMENT_WEIGHT) * self.gflops + \
            MEASUREMENT_WEIGHT * gflops
        self.measured = True

    def estimate(self, samples: int, steps: int, flows_to_run: int) -> PlanCostEstimate:
        ms_per_sample = flows_to_run * steps * self.ms_per_row_call()
        full_ms = samples * ms_per_sample
        k = provisional_sample_count(samples, ms_per_sample, full_ms)
        return PlanCostEstimate(
            full_ms=full_ms, flows_to_run=flows_to_run, ms_per_sample=ms_per_sample, measured=self.measured,
            provisional_samples=k, provisional_ms=None if k is None else k * ms_per_sample,
        )
