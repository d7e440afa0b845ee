#!/usr/bin/env python
"""Cold and warm wall time of every ``nonholo`` verb, each in a fresh process, beside a
reference U: a fresh ``python`` that imports JAX and diffrax, compiles and runs one Dopri8
solve of a 6-state ODE saved at 801 times (the machine's own speed at compiling a small
diffrax program, so that figures from machines in different states can be compared).

For each verb: cold (an empty cache folder, ``NONHOLO_CACHE_DIR``: traces, compiles, keeps
its programs), then warm (the same command again: programs read from the cache). Wall time
of the whole process: imports, compile, compute, files and figures. After the sweep verb,
``sweeps/clothoid_path.toml`` (another path, another geometry axis) in the same cache, with
the number of files it added to the cache.

    python benchmarks/bench_verbs.py [--verbs sweep,simulate,sensitivities,help] [--envelope]

The envelope verb (``sweeps/envelope.toml``, minutes cold) runs with ``--envelope``, and after
it, in its cache, a 50 x 50 (R1, mu) envelope with dv*/dmu and dv*/dR1, cold (another
program: 64 points per call) and warm, with the compute seconds the command reports.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

REFERENCE = """
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp, diffrax as dfx
def f(t, y, args):
    return jnp.stack([y[1], -y[0], y[3], -0.5 * y[2], jnp.sin(y[0]), jnp.cos(y[2])])
ts = jnp.linspace(0.0, 10.0, 801)
sol = dfx.diffeqsolve(dfx.ODETerm(f), dfx.Dopri8(), 0.0, 10.0, None, jnp.ones(6),
                      saveat=dfx.SaveAt(ts=ts), stepsize_controller=dfx.PIDController(
                          rtol=1e-8, atol=1e-8), max_steps=4096)
sol.ys.block_until_ready()
"""

#: Each verb's command (``{out}``: a fresh output folder).
VERBS = {
    "sweep": ["sweep", "sweeps/radius_speed_friction.toml", "--out", "{out}", "--no-progress"],
    "simulate": ["simulate", "--robot", "three_wheel", "--scenario", "paper", "--out", "{out}"],
    "sensitivities": [
        "sensitivities",
        "sweeps/paper.toml",
        "--metric",
        "energy",
        "--param",
        "robot.m1",
        "--param",
        "robot.r",
    ],  # fmt: skip
    "envelope": ["envelope", "sweeps/envelope.toml", "--out", "{out}"],
    "help": ["--help"],
}


#: Run after the sweep verb, in its cache: a config of another structure (a path of seven
#: segments with clothoids, another geometry axis) that runs the same program.
OTHER = ["sweep", "sweeps/clothoid_path.toml", "--out", "{out}", "--no-progress"]


def _wall(argv: list[str], env: dict, output: bool = False):
    start = time.perf_counter()
    proc = subprocess.run(argv, cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed ({proc.returncode}):\n{proc.stderr[-2000:]}")
    return (wall, proc.stderr) if output else wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--verbs", default="sweep,simulate,sensitivities,help")
    ap.add_argument("--envelope", action="store_true", help="also the envelope verb")
    args = ap.parse_args()
    verbs = [v for v in args.verbs.split(",") if v]
    if args.envelope and "envelope" not in verbs:
        verbs.append("envelope")
    unknown = [v for v in verbs if v not in VERBS]
    if unknown:
        raise SystemExit(f"--verbs: unknown {unknown}; accepted: {', '.join(VERBS)}")
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, {platform.platform()}")
    env = dict(os.environ)
    u = _wall([sys.executable, "-c", REFERENCE], env)
    print(f"reference U (import jax + diffrax, compile and run one Dopri8 solve): {u:.1f} s")
    nonholo = str(Path(sys.executable).with_name("nonholo"))
    with tempfile.TemporaryDirectory(prefix="nonholo-bench-verbs-") as tmp:
        for verb in verbs:
            env = dict(os.environ, NONHOLO_CACHE_DIR=str(Path(tmp) / f"cache-{verb}"))
            times = []
            for run in ("cold", "warm"):
                out = str(Path(tmp) / f"{verb}-{run}")
                argv = [nonholo] + [a.format(out=out) for a in VERBS[verb]]
                times.append(_wall(argv, env))
            cold, warm = times
            print(f"{verb:14s} cold {cold:6.1f} s ({cold / u:4.1f} U)   warm {warm:6.1f} s "
                  f"({warm / u:4.1f} U)   nonholo {' '.join(VERBS[verb])}")  # fmt: skip
            if verb == "envelope":  # a 50 x 50 (R1, mu) envelope with both derivatives
                config = Path(tmp) / "envelope_50x50.toml"
                text = (ROOT / "sweeps" / "envelope.toml").read_text()
                config.write_text(text.replace("num = 12", "num = 50").replace("num = 8", "num = 50"))
                for run in ("cold", "warm"):
                    out = str(Path(tmp) / f"envelope-50-{run}")
                    argv = [nonholo, "envelope", str(config), "--out", out, "--no-figures"]
                    wall, stderr = _wall(argv, env, output=True)
                    compute = next((line.split()[1] for line in stderr.splitlines()
                                    if line.startswith("compute")), "?")  # fmt: skip
                    print(f"{'  50 x 50':14s} {run} {wall:6.1f} s ({wall / u:4.1f} U), compute "
                          f"{compute} s   nonholo envelope (R1, mu: 50 x 50, dv*/dmu, dv*/dR1)")
            if verb == "sweep":  # another config, after the quick start, in the same cache
                cache = Path(env["NONHOLO_CACHE_DIR"])
                before = set(cache.rglob("*"))
                out = str(Path(tmp) / "sweep-other")
                argv = [nonholo] + [a.format(out=out) for a in OTHER]
                other = _wall(argv, env)
                new = len(set(cache.rglob("*")) - before)
                print(f"{'  then':14s} {other:6.1f} s ({other / u:4.1f} U), {new} new cache "
                      f"entries   nonholo {' '.join(OTHER)}")  # fmt: skip


if __name__ == "__main__":
    main()
