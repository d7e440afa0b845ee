"""What ``import nonholo`` and ``nonholo --help`` cost against ``import jax``: each in a fresh
interpreter, the median of several tries (after one untimed warm-up of each, so that the file
cache is warm), and the cost of the first use of the model (``nonholo.simulate``, which loads
JAX, diffrax and the model) and of the sweep files (``nonholo.sweep``: pydantic, xarray, zarr).

    python benchmarks/bench_import.py [--tries 7]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

PROBES = {
    "import jax": "import jax",
    "import nonholo": "import nonholo",
    "nonholo.simulate (model loaded)": "import nonholo; nonholo.simulate",
    "nonholo.sweep (files loaded)": "import nonholo.sweep",
    "nonholo --help": "import sys; sys.argv = ['nonholo', '--help']; "
    "from nonholo.cli import main; main()",
}


def _time(code: str) -> float:
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tries", type=int, default=7)
    args = ap.parse_args()
    for code in PROBES.values():
        _time(code)  # warm the file cache
    medians = {}
    for label, code in PROBES.items():
        medians[label] = statistics.median(_time(code) for _ in range(args.tries))
    base = medians["import jax"]
    for label, t in medians.items():
        print(f"{label:34s} {t:6.2f} s  ({t - base:+.2f} s against import jax)")


if __name__ == "__main__":
    main()
