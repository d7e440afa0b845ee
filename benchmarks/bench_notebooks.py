#!/usr/bin/env python
"""Wall time of each notebook in notebooks/, executed top to bottom in a fresh kernel, one
at a time (nothing else should run on the machine), against the 2-minute budget of each.

The persistent compilation cache is pointed at a fresh folder, so every notebook compiles
from cold, as on a fresh machine; ``--warm`` then runs it again in a new kernel on the same
folder (what a second session on the machine takes: the notebooks call
`nonholo.use_compilation_cache`). Run: ``python benchmarks/bench_notebooks.py [--warm]
[NAME ...]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import jupytext
import nbclient

REPO = Path(__file__).resolve().parents[1]
BUDGET = 120.0  # s, each notebook alone on a 2-core machine


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", help="notebook names (default: all)")
    parser.add_argument(
        "--warm",
        action="store_true",
        help="run each notebook a second time on the same cache folder",
    )
    args = parser.parse_args()
    names = args.names or sorted(p.stem for p in (REPO / "notebooks").glob("*.ipynb"))
    os.environ["PYTHONPATH"] = os.pathsep.join([str(REPO / "src"),
                                                os.environ.get("PYTHONPATH", "")])  # fmt: skip
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python "
          f"{platform.python_version()}")  # fmt: skip
    over = 0
    for name in names:
        os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="nonholo-nb-cache-")
        for attempt in ("cold", "warm") if args.warm else ("cold",):
            nb = jupytext.read(REPO / "notebooks" / f"{name}.ipynb")
            client = nbclient.NotebookClient(
                nb,
                timeout=900,
                kernel_name="python3",
                resources={"metadata": {"path": str(REPO / "notebooks")}},
            )
            start = time.perf_counter()
            client.execute()
            elapsed = time.perf_counter() - start
            verdict = "ok" if elapsed < BUDGET else "OVER BUDGET"
            over += elapsed >= BUDGET
            print(f"{name:28s} {attempt} {elapsed:7.1f} s   (budget {BUDGET:.0f} s: {verdict})",
                  flush=True)  # fmt: skip
    return 1 if over else 0


if __name__ == "__main__":
    sys.exit(main())
