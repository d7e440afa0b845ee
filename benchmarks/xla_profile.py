"""Where a compiled sweep chunk spends its time, by nonholo source function.

Profiles the compiled chunk function of a sweep with `jax.profiler` (XLA:CPU records one
event per executed thunk, nested for loop bodies), takes each event's exclusive time (its
duration less that of the events nested in it; a loop's own bookkeeping stays with the loop
instruction) and charges it to the Python call stack that XLA keeps for each HLO instruction
(the `StackFrames` tables of the optimized module's text). The report lists, for every
function of nonholo on those stacks, the share of the chunk's thunk time spent under it
(inclusive: a function and its callers both count it), and the instructions that took
longest with their innermost nonholo frame.

Run: ``python benchmarks/bench_sweep.py CONFIG --xla-profile N`` (N chunks profiled).
"""

from __future__ import annotations

import collections
import glob
import gzip
import json
import re
import tempfile
import time

#: Package folder whose frames are reported (a path component of the frame's file name).
PACKAGE = "/nonholo/"


def _frames(hlo_text: str):
    """instruction name -> tuple of (function, file, line), innermost first."""
    sections = {}
    current = None
    for line in hlo_text.splitlines():
        if line in ("FileNames", "FunctionNames", "FileLocations", "StackFrames"):
            current = sections.setdefault(line, {})
            continue
        if current is not None:
            m = re.match(r"(\d+) (.*)$", line)
            if m:
                current[int(m.group(1))] = m.group(2)
                continue
            current = None
    files = {k: v.strip('"') for k, v in sections.get("FileNames", {}).items()}
    funcs = {k: v.strip('"') for k, v in sections.get("FunctionNames", {}).items()}
    locs = {}
    for k, v in sections.get("FileLocations", {}).items():
        f = dict(re.findall(r"(\w+)=(\d+)", v))
        locs[k] = (funcs.get(int(f["function_name_id"]), "?"),
                   files.get(int(f["file_name_id"]), "?"), int(f["line"]))  # fmt: skip
    parent, loc_of = {}, {}
    for k, v in sections.get("StackFrames", {}).items():
        f = dict(re.findall(r"(\w+)=(\d+)", v))
        loc_of[k] = int(f["file_location_id"])
        parent[k] = int(f["parent_frame_id"]) - 1  # printed one-based; 0: none

    def chain(frame_id):
        out, seen = [], set()
        while frame_id in loc_of and frame_id not in seen:
            seen.add(frame_id)
            out.append(locs.get(loc_of[frame_id], ("?", "?", 0)))
            frame_id = parent.get(frame_id, 0)
        return tuple(out)

    stacks = {}
    for line in hlo_text.splitlines():
        m = re.match(r"\s*(?:ROOT )?%?([\w.\-]+) = .*stack_frame_id=(\d+)", line)
        if m:
            stacks[m.group(1)] = chain(int(m.group(2)))
    return stacks


def _exclusive_times(trace_events):
    """(instruction name, exclusive microseconds) of each thunk event; the time of events
    that are not instructions (executors, waits) goes to the nearest enclosing one."""
    by_tid = collections.defaultdict(list)
    for e in trace_events:
        if e.get("ph") == "X" and not e["name"].startswith("$"):
            by_tid[e["tid"]].append(e)
    out = collections.Counter()
    for events in by_tid.values():
        events.sort(key=lambda e: (e["ts"], -e["dur"]))
        stack = []
        for e in events:
            while stack and stack[-1]["ts"] + stack[-1]["dur"] < e["ts"] + e["dur"] - 0.01:
                stack.pop()
            e["_parent"] = stack[-1] if stack else None
            e["_child"] = 0.0
            if stack:
                stack[-1]["_child"] += e["dur"]
            stack.append(e)
        for e in events:
            own = e["dur"] - e["_child"]
            owner = e
            while owner is not None and not re.match(r"[\w.\-]+$", owner["name"]):
                owner = owner["_parent"]
            if owner is not None:
                out[owner["name"]] += own
    return out


def profile_chunks(evaluator, num_chunks: int, top: int = 12) -> str:
    """Compile ``evaluator``'s chunk function ahead of time, run ``num_chunks`` chunks once
    unprofiled and once profiled, and return the report (module docstring)."""
    import jax

    gv, ev, mu, _, _ = evaluator._inputs(0)
    start = time.perf_counter()
    base = evaluator._base_leaves()
    compiled = evaluator._build().lower(gv, ev, mu, base).compile()
    compile_s = time.perf_counter() - start
    stacks = _frames(compiled.compiled.as_text())
    chunks = [(*evaluator._inputs(i)[:3], base)
              for i in range(min(num_chunks, evaluator.num_chunks))]  # fmt: skip
    for args in chunks:
        jax.block_until_ready(compiled(*args))
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        with jax.profiler.trace(tmp, create_perfetto_trace=True):
            for args in chunks:
                jax.block_until_ready(compiled(*args))
        wall = time.perf_counter() - start
        (path,) = glob.glob(f"{tmp}/**/*.trace.json.gz", recursive=True)
        with gzip.open(path) as f:
            trace = json.load(f)
    times = _exclusive_times(trace["traceEvents"] if isinstance(trace, dict) else trace)
    total = sum(times.values()) or 1.0
    by_function = collections.Counter()
    unattributed = 0.0
    for name, us in times.items():
        ours = [(fn, file.rsplit(PACKAGE, 1)[1]) for fn, file, _ in stacks.get(name, ())
                if PACKAGE in file]  # fmt: skip
        if not ours:
            unattributed += us
        for key in dict.fromkeys(ours):  # each function once per instruction
            by_function[key] += us
    lines = [
        f"xla profile: {len(chunks)} chunk(s), compile {compile_s:.1f} s, profiled wall "
        f"{wall:.3f} s (the profiler slows small thunks), thunk time {total / 1e3:.1f} ms",
        "share of thunk time under each nonholo function (inclusive):",
    ]
    for (fn, file), us in by_function.most_common(top * 2):
        lines.append(f"  {100 * us / total:5.1f} %  {fn}  ({file})")
    lines.append(f"  {100 * unattributed / total:5.1f} %  (no nonholo frame)")
    lines.append("longest instructions (exclusive), innermost nonholo frame:")
    for name, us in times.most_common(top):
        inner = next(((fn, file.rsplit(PACKAGE, 1)[1], ln) for fn, file, ln in
                      stacks.get(name, ()) if PACKAGE in file), None)  # fmt: skip
        where = f"{inner[0]} ({inner[1]}:{inner[2]})" if inner else "-"
        lines.append(f"  {100 * us / total:5.1f} %  {name:32s} {where}")
    return "\n".join(lines)
