"""`goalflow-viz ARGS` with every interactive session progressive: `python -m tests.browser.progressive_cli K ARGS`.

The demo checkpoint plans in ~100 ms, under the 150 ms at which `estimate_plan` splits a re-plan, so a served session
would never show a provisional stage. The session takes `provisional_samples` (K > 0: always a provisional stage of
K samples, then the full plan), but no command-line flag reaches it; this runs the real command with the
session class `serve_interactive` builds given that K, and nothing else changed.
"""

from __future__ import annotations

import sys
from typing import Any

from goalflow_viz.cli import main
from goalflow_viz.interactive import servers
from goalflow_viz.interactive.session import InteractiveSession


def run(provisional_samples: int, arguments: list[str]) -> None:
    class ProgressiveSession(InteractiveSession):
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            kwargs["provisional_samples"] = provisional_samples
            super().__init__(*args, **kwargs)

    servers.InteractiveSession = ProgressiveSession  # type: ignore[misc]  # what serve_interactive constructs
    sys.argv = ["goalflow-viz", *arguments]
    main()


if __name__ == "__main__":
    run(int(sys.argv[1]), sys.argv[2:])
