"""Median CPU latency of the perception trunk (backbone + BEV downscale + BEV semantic head), batch 1.

Also prints the FLOP count (torch FlopCounterMode, conv/matmul only), which does not depend on machine load.

Usage: .venv/bin/python benchmarks/bench_perception.py [--config demo|official] [--runs 20] [--threads 2]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from torch.utils.flop_counter import FlopCounterMode

from goalflow_core.model.perception import (
    PerceptionConfig,
    TransfuserBackbone,
    make_bev_downscale,
    make_bev_semantic_head,
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--config", choices=("demo", "official"), default="demo")
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--d-model", type=int, default=256)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    config = PerceptionConfig.demo() if args.config == "demo" else PerceptionConfig.official()
    backbone = TransfuserBackbone(config).eval()
    downscale = make_bev_downscale(config.c5_channels, args.d_model).eval()
    head = make_bev_semantic_head(config.bev_features_channels, config.num_bev_classes, config.bev_semantic_size)
    head.eval()
    image = torch.rand(1, 3, *config.camera_size)
    lidar = torch.rand(1, config.lidar_in_channels, *config.lidar_size)
    times_ms = []
    with torch.inference_mode():
        for i in range(args.runs + 2):
            start = time.perf_counter()
            fused, topdown = backbone(image, lidar)
            tokens = downscale(fused).flatten(2).transpose(1, 2)  # (1, D, 8, 8) -> (1, 64, D)
            logits = head(topdown)
            if i >= 2:  # two warm-up runs
                times_ms.append((time.perf_counter() - start) * 1e3)
    counter = FlopCounterMode(display=False)
    with torch.inference_mode(), counter:
        head(backbone(image, lidar).topdown)
    n_params = sum(p.numel() for p in backbone.parameters())
    print(
        f"{args.config}: image {tuple(image.shape)} lidar {tuple(lidar.shape)} -> fused {tuple(fused.shape)}, "
        f"tokens {tuple(tokens.shape)}, bev logits {tuple(logits.shape)}; backbone params {n_params / 1e6:.2f} M"
    )
    print(
        f"median {statistics.median(times_ms):.1f} ms, min {min(times_ms):.1f} ms over {len(times_ms)} runs, "
        f"{args.threads} threads; {counter.get_total_flops() / 1e9:.2f} GFLOP (load-independent)"
    )


if __name__ == "__main__":
    main()
