#!/usr/bin/env bash
# Build NAVSIM v2.2's own virtual environment for scripts/navsim_v22_crosscheck.py (cross-check harness, v2.2 half).
# A developer tool: never the project's .venv, and nothing in the package, the tests or CI uses it.
#
# Usage:
#   scripts/navsim_v22_venv.sh NAVSIM_SRC NUPLAN_SRC [VENV]        (VENV defaults to /tmp/navsim22_venv)
#
# NAVSIM_SRC: github.com/autonomousvision/navsim exported at refs/tags/v2.2 (commit 359c7f7, the tag moved onto the
#             fix of NAVSIM #151); it must hold setup.py and navsim/ (the yaml configs are read from here later).
# NUPLAN_SRC: github.com/motional/nuplan-devkit exported at the tag nuplan-devkit-v1.2 (the devkit v2.2 pins).
# With a bare git directory of each (e.g. from the session's `fetch` tool), the exports are:
#   git -C NAVSIM_GITDIR archive refs/tags/v2.2 -- . ':(exclude)assets/navsim_transparent.png' \
#       ':(exclude)assets/navsimv2_e2e_banner.png' ':(exclude)assets/navsimv2_warmup_banner.png' | tar -x -C NAVSIM_SRC
#   git -C NUPLAN_GITDIR archive refs/tags/nuplan-devkit-v1.2 | tar -x -C NUPLAN_SRC
# (mirrors may lack those three README images under assets/: a plain `git archive` then stops with "invalid
# object"; they are not code. With the excludes git still prints that message once, and exits 0.) Set NAVSIM_GITDIR / NUPLAN_GITDIR and this script does the export itself when
# NAVSIM_SRC / NUPLAN_SRC do not exist yet.
#
# Re-runnable: an existing VENV is reused and brought to the pins below (pip is idempotent); REBUILD=1 starts over.
# What it installs, and why:
# - Python 3.11 (PYTHON=python3.11 by default); numpy 1.26.4, pandas 2.2.3 as the v2.2 note pins; hydra-core 1.3.2
#   with omegaconf 2.3.0 (NAVSIM's own pin hydra-core 1.2.0 fails to import on 3.11: "mutable default");
#   SQLAlchemy 1.4.54; the rest of what nuplan-devkit's map / scenario / simulation and NAVSIM's scoring import,
#   every one pinned to the version this script was validated with, so that a later run gets the same numbers
#   (users report EPDMS that moves with numpy / BLAS / devkit versions: NAVSIM #146, #172);
# - pytest: nuplan/database/utils/pointclouds/lidar.py imports it at module level (navsim.common.dataclasses
#   imports lidar.py), so the real module loads instead of needing a stand-in;
# - never torch, pytorch_lightning or ray: the two modules on the scoring path that import torch
#   (navsim.agents.abstract_agent, nuplan's agents_preprocessing) are replaced in the harness's process by the
#   torch-free stand-ins in scripts/navsim_v22_standins/; the sequential loop replaces Ray's worker;
# - nuplan-devkit and navsim with --no-deps (their requirement files pin torch, an old numpy, opencv builds and
#   ray; none of that is needed to score).
# At the end it imports the scoring path with the stand-ins and checks that torch did not come in, and writes
# VENV/navsim_v22_sources.json (source folders, tag commits when known, pip freeze).
set -euo pipefail

if [ $# -lt 2 ]; then
  sed -n '2,12p' "$0" >&2
  exit 2
fi
NAVSIM_SRC="$(realpath -m "$1")"
NUPLAN_SRC="$(realpath -m "$2")"
VENV="$(realpath -m "${3:-/tmp/navsim22_venv}")"
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
PYTHON_BIN="${PYTHON:-python3.11}"

NAVSIM_TAG=refs/tags/v2.2
NUPLAN_TAG=refs/tags/nuplan-devkit-v1.2
NAVSIM_COMMIT=unknown
NUPLAN_COMMIT=unknown
if [ -n "${NAVSIM_GITDIR:-}" ]; then
  NAVSIM_COMMIT="$(git -C "$NAVSIM_GITDIR" rev-parse "$NAVSIM_TAG^{commit}")"
  if [ ! -e "$NAVSIM_SRC/setup.py" ]; then
    mkdir -p "$NAVSIM_SRC"
    git -C "$NAVSIM_GITDIR" archive "$NAVSIM_TAG" -- . ':(exclude)assets/navsim_transparent.png' \
      ':(exclude)assets/navsimv2_e2e_banner.png' ':(exclude)assets/navsimv2_warmup_banner.png' | tar -x -C "$NAVSIM_SRC"
  fi
fi
if [ -n "${NUPLAN_GITDIR:-}" ]; then
  NUPLAN_COMMIT="$(git -C "$NUPLAN_GITDIR" rev-parse "$NUPLAN_TAG^{commit}")"
  if [ ! -e "$NUPLAN_SRC/setup.py" ]; then
    mkdir -p "$NUPLAN_SRC"
    git -C "$NUPLAN_GITDIR" archive "$NUPLAN_TAG" | tar -x -C "$NUPLAN_SRC"
  fi
fi
for f in "$NAVSIM_SRC/setup.py" "$NAVSIM_SRC/navsim/evaluate/pdm_score.py" \
         "$NAVSIM_SRC/navsim/planning/script/config/pdm_scoring/scorer/pdm_scorer.yaml" \
         "$NUPLAN_SRC/setup.py" "$NUPLAN_SRC/nuplan/common/maps/nuplan_map/map_factory.py"; do
  [ -e "$f" ] || { echo "missing $f: export the trees first (see the header of $0)" >&2; exit 2; }
done
# v2.2's one-stage scorer takes a traffic policy and scores TLC; the #151 fix recomputes the score after the filter
grep -q "traffic_agents_policy" "$NAVSIM_SRC/navsim/evaluate/pdm_score.py" \
  || { echo "$NAVSIM_SRC is not NAVSIM v2.x (pdm_score has no traffic_agents_policy)" >&2; exit 2; }
grep -q "modified_any" "$NAVSIM_SRC/navsim/evaluate/pdm_score.py" \
  || echo "warning: $NAVSIM_SRC predates the NAVSIM #151 fix (the v2.2 tag has it): the human filter will not recompute" >&2

"$PYTHON_BIN" -c 'import sys; assert sys.version_info[:2] == (3, 11), f"need Python 3.11, got {sys.version}"'
if [ "${REBUILD:-0}" = 1 ]; then rm -rf "$VENV"; fi
if [ ! -x "$VENV/bin/python" ]; then "$PYTHON_BIN" -m venv "$VENV"; fi
PIP=("$VENV/bin/python" -m pip install -q)

# The pins NAVSIM v2.2's scoring path needs (the note's), then the rest at the versions validated here.
"${PIP[@]}" \
  "numpy==1.26.4" "pandas==2.2.3" "hydra-core==1.3.2" "omegaconf==2.3.0" "SQLAlchemy==1.4.54" \
  "shapely==2.2.0" "geopandas==1.1.4" "pyogrio==0.13.0" "fiona==1.10.1" "rasterio==1.4.4" "pyproj==3.7.2" \
  "scipy==1.17.1" "casadi==3.8.2" "rtree==1.4.1" "pyquaternion==0.9.9" "pillow==13.0.0" "matplotlib==3.11.2" \
  "opencv-python-headless==4.11.0.86" "tqdm==4.70.2" "retry==0.9.2" "psutil==7.2.2" "ujson==6.1.0" \
  "cachetools==8.0.5" "aioboto3==15.5.0" "aiofiles==25.1.0" "requests==2.34.2" "pytest==9.2.0" "PyYAML==6.0.5"
"${PIP[@]}" --no-deps "$NUPLAN_SRC"
"${PIP[@]}" --no-deps "$NAVSIM_SRC"

# Smoke test: the scoring path imports with the stand-ins, and torch / lightning / ray stay out.
NUPLAN_MAPS_ROOT="${NUPLAN_MAPS_ROOT:-/tmp}" "$VENV/bin/python" - "$HERE/navsim_v22_standins" <<'PY'
import importlib, sys
from pathlib import Path
standins = Path(sys.argv[1])
for package in ("navsim.agents", "nuplan.planning.training.preprocessing.utils"):
    importlib.import_module(package).__path__.insert(0, str(standins.joinpath(*package.split("."))))
import navsim.planning.script.run_pdm_score_one_stage  # noqa: F401  compute_final_scores & co
import navsim.evaluate.pdm_score  # noqa: F401
import navsim.planning.metric_caching.metric_cache_processor  # noqa: F401
import navsim.traffic_agents_policies.log_replay_traffic_agents  # noqa: F401
import navsim.traffic_agents_policies.navsim_IDM_traffic_agents  # noqa: F401
import navsim.agents.constant_velocity_agent, navsim.agents.human_agent  # noqa: F401, E401
pulled = sorted(m for m in ("torch", "pytorch_lightning", "ray") if m in sys.modules)
assert not pulled, f"the scoring path pulled {pulled}"
print("NAVSIM v2.2 scoring path imports without torch")
PY

"$VENV/bin/python" - "$VENV/navsim_v22_sources.json" "$NAVSIM_SRC" "$NAVSIM_TAG" "$NAVSIM_COMMIT" \
  "$NUPLAN_SRC" "$NUPLAN_TAG" "$NUPLAN_COMMIT" <<'PY'
import json, subprocess, sys
out, navsim_src, navsim_tag, navsim_commit, nuplan_src, nuplan_tag, nuplan_commit = sys.argv[1:]
freeze = subprocess.run([sys.executable, "-m", "pip", "freeze"], capture_output=True, text=True, check=True).stdout
json.dump({"navsim": {"source": navsim_src, "tag": navsim_tag, "commit": navsim_commit},
           "nuplan_devkit": {"source": nuplan_src, "tag": nuplan_tag, "commit": nuplan_commit},
           "python": sys.version, "pip_freeze": freeze.split()}, open(out, "w"), indent=1)
print(f"wrote {out}")
PY
echo "NAVSIM v2.2 venv ready: $VENV (configs are read from $NAVSIM_SRC/navsim: pass --navsim-source if it moves)"
