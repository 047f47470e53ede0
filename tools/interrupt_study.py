"""Ctrl-C a study in the middle, then run the same command again: what was kept, what was flown.

    .venv/bin/python tools/interrupt_study.py [--after 60] [--out DIR] -- SPEC [companion study options]

Starts ``companion study SPEC --out DIR ...`` with SIGINT at its default action (a background job
of a non-interactive shell has it ignored, so ``kill -INT`` from a script would do nothing), sends
SIGINT once ``--after`` runs are in DIR/runs.jsonl, waits for it to stop, then runs the same
command to the end and prints the runs recorded at each step.
"""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import time
from pathlib import Path


def recorded(out: Path) -> int:
    """Runs in the results file (its first line is the study's header)."""
    path = out / "runs.jsonl"
    return max(0, len(path.read_text().splitlines()) - 1) if path.exists() else 0


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--after", type=int, default=60, help="runs in the file before the SIGINT")
    ap.add_argument("--out", type=Path, default=Path("out/interrupt_study"))
    ap.add_argument("study", nargs=argparse.REMAINDER, help="SPEC and companion study options")
    args = ap.parse_args(argv)
    rest = [a for a in args.study if a != "--"]
    if not rest:
        ap.error("name the spec")
    cmd = [sys.executable, "-m", "companion.cli", "study", *rest, "--out", str(args.out)]
    print("$", " ".join(cmd), flush=True)
    with subprocess.Popen(cmd, preexec_fn=_default_sigint) as proc:  # noqa: PLW1509 - no threads here
        while recorded(args.out) < args.after and proc.poll() is None:
            time.sleep(0.2)
        at_signal = recorded(args.out)
        proc.send_signal(signal.SIGINT)
        rc = proc.wait()
    kept = recorded(args.out)
    print(f"SIGINT with {at_signal} runs recorded; exit {rc}; {kept} runs kept", flush=True)
    t0 = time.monotonic()
    rc2 = subprocess.call(cmd)
    total = recorded(args.out)
    print(f"again: exit {rc2} in {time.monotonic() - t0:.1f} s; {total} runs recorded, "
          f"{total - kept} flown by the second command", flush=True)
    return 0 if rc2 == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
