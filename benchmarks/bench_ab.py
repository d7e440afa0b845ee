#!/usr/bin/env python
"""A sweep config's compute under two (or more) source trees of nonholo, interleaved pass by
pass, so that the machine's drift (up to 2x within an hour on a shared VM) hits each alike.

Each tree gets a worker process (``PYTHONPATH=TREE/src``, a cache folder of its own) that
builds and compiles the config's chunk program once; then every round runs one pass over all
chunks in each worker in turn (K chunks at once, as `nonholo sweep`'s local executor does),
and the medians are compared. Compile times are not reported.

Run: ``python benchmarks/bench_ab.py CONFIG TREE_A TREE_B [--threads K] [--passes P]``, e.g.
a checkout of the previous commit (``git worktree add ../base HEAD~1``) against this one.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _worker(config: str, threads: int) -> None:
    import nonholo

    nonholo.keep_freed_memory()  # as the `nonholo` command does
    from nonholo._files.sweep_file import load_sweep
    from nonholo._runners import executors

    plan = load_sweep(config)
    evaluator = executors.BACKEND.evaluator(plan)
    evaluator.compile()
    print("ready", plan.num_runs, nonholo.__file__, flush=True)
    for _ in sys.stdin:
        start = time.perf_counter()
        for _ in executors.evaluate_chunks(evaluator, range(evaluator.num_chunks), threads=threads):
            pass
        print(time.perf_counter() - start, flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("config", type=Path)
    ap.add_argument("trees", nargs="+", type=Path, help="checkouts of nonholo (their src/ is used)")
    ap.add_argument("--threads", type=int, default=2, help="chunks at once (2)")
    ap.add_argument("--passes", type=int, default=4, help="passes over all chunks per tree (4)")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        return _worker(str(args.config), args.threads)

    procs, runs = [], None
    with tempfile.TemporaryDirectory() as tmp:
        for k, tree in enumerate(args.trees):
            env = dict(os.environ, PYTHONPATH=str(tree.resolve() / "src"),
                       NONHOLO_CACHE_DIR=str(Path(tmp) / f"cache{k}"))  # fmt: skip
            p = subprocess.Popen(
                [sys.executable, __file__, str(args.config), str(tree), "--worker",
                 "--threads", str(args.threads)],
                env=env, text=True, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            )  # fmt: skip
            while True:  # compile one at a time
                line = p.stdout.readline()
                if not line:
                    raise SystemExit(f"the worker for {tree} ended before it was ready")
                if line.startswith("ready"):
                    _, n, where = line.split(maxsplit=2)
                    runs = int(n)
                    print(f"{tree}: nonholo from {where.strip()}", flush=True)
                    break
            procs.append(p)
        times = [[] for _ in procs]
        for _ in range(args.passes):
            for p, t in zip(procs, times, strict=True):
                p.stdin.write("go\n")
                p.stdin.flush()
                t.append(float(p.stdout.readline()))
        for p in procs:
            p.stdin.close()
            p.wait()
    print(f"== bench_ab: {args.config}, {runs:,} runs, {args.threads} chunk(s) at once, "
          f"{args.passes} interleaved passes")  # fmt: skip
    for tree, t in zip(args.trees, times, strict=True):
        m = statistics.median(t)
        print(f"{str(tree):30s} median {m:.3f} s ({runs / m:,.0f} runs/s): "
              + " ".join(f"{x:.3f}" for x in t))  # fmt: skip


if __name__ == "__main__":
    main()
