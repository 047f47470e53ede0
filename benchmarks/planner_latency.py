"""Planner latency: the same as ``companion bench planner``, as a script.

    .venv/bin/python benchmarks/planner_latency.py [--config configs/paper.yaml] [--json OUT]

Prints median, p95 and max solve time over a fixed set of planning problems taken from
seeded simulated missions, and the ratio against a cold-start baseline run in the same process.
"""

from __future__ import annotations

import sys

from companion.cli.main import main

if __name__ == "__main__":
    sys.exit(main(["bench", "planner", *sys.argv[1:]]))
