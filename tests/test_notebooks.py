"""The notebooks in notebooks/: each jupytext pair (percent .py + .ipynb, outputs stripped)
in sync (fast, no kernel), and each notebook executed top to bottom in a fresh kernel
(slow; their 2-minute budget is measured by benchmarks/bench_notebooks.py)."""

import os
import time
from pathlib import Path

import jupytext
import pytest

REPO = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((REPO / "notebooks").glob("*.ipynb"))
NAMES = [p.stem for p in NOTEBOOKS]
#: The budget of each notebook, 2 minutes alone on a 2-core machine, is measured by
#: benchmarks/bench_notebooks.py (this test executes them: an error fails CI, and prints
#: the time).
BUDGET = 120.0
#: Under pytest-xdist the other worker shares the two cores (about twice the time).
SHARED = 2.0 if os.environ.get("PYTEST_XDIST_WORKER") else 1.0


def test_notebooks_are_there():
    assert {"01_paper_reproduction", "02_parameter_sweep", "03_speed_envelope",
            "04_design_sensitivities"} <= set(NAMES)  # fmt: skip


@pytest.mark.parametrize("name", NAMES)
def test_pair_in_sync_and_stripped(name):
    ipynb = REPO / "notebooks" / f"{name}.ipynb"
    py = REPO / "notebooks" / f"{name}.py"
    nb = jupytext.read(ipynb)
    text = jupytext.writes(nb, fmt="py:percent")
    assert text == py.read_text(), f"{name}: .ipynb and .py differ; run jupytext --sync"
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert not cell.get("outputs") and cell.get("execution_count") is None, (
                f"{name}: outputs must be stripped from the committed .ipynb"
            )
    first = nb.cells[0]
    assert first.cell_type == "markdown" and "**Question.**" in first.source, (
        f"{name}: must open with a markdown cell stating its question"
    )
    assert "**Equations.**" in first.source, f"{name}: the first cell states its equations"
    for cell in nb.cells:
        assert "shared/" not in cell.source and "/work/" not in cell.source, (
            f"{name}: user-facing text must not point outside the repository"
        )


#: Notebooks executed by the heavy checks only: none. Each runs in the slow suite, so in CI
#: (0.5-2.5 min each on 2 cores), and is checked in sync with its script above.
HEAVY: set[str] = set()


@pytest.mark.parametrize("name", [
    pytest.param(n, marks=pytest.mark.heavy if n in HEAVY else pytest.mark.slow) for n in NAMES
])  # fmt: skip
def test_notebook_runs(name, monkeypatch):
    nbclient = pytest.importorskip("nbclient")
    src = str(REPO / "src")
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([src, os.environ.get("PYTHONPATH", "")]))
    nb = jupytext.read(REPO / "notebooks" / f"{name}.ipynb")
    where = {"metadata": {"path": str(REPO / "notebooks")}}
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3", resources=where)
    start = time.perf_counter()
    client.execute()
    elapsed = time.perf_counter() - start
    # Timed, not asserted: a speed target is measured by a benchmark
    # (benchmarks/bench_notebooks.py, each notebook alone), never by a timed test.
    print(f"{name}: {elapsed:.1f} s (budget {BUDGET * SHARED:.0f} s, measured by the benchmark)")
