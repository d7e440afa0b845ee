"""The notebooks in notebooks/: each jupytext pair (percent .py + .ipynb, outputs stripped)
in sync (fast, no kernel), and each notebook executed top to bottom in a fresh kernel
within its time budget (slow: under two minutes each, alone on a 2-core machine)."""

import os
import time
from pathlib import Path

import jupytext
import pytest

REPO = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((REPO / "notebooks").glob("*.ipynb"))
NAMES = [p.stem for p in NOTEBOOKS]
#: Seconds a notebook may take: the budget is 2 minutes on a 2-core machine, the notebook
#: alone (measured here with `-p no:xdist`: 04 66 s, 03 ~60 s, 01 and 02 ~40 s; CI runs them so).
BUDGET = 120.0
#: Under pytest-xdist (the default: two workers) the other worker shares the two cores, which
#: about doubles a notebook's time (04: 182 s beside the envelope checks).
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


#: Executed by the heavy checks only (none: all four run in the slow suite, so in CI).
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
    print(f"{name}: {elapsed:.1f} s")
    budget = BUDGET * SHARED
    assert elapsed < budget, f"{name} took {elapsed:.0f} s (budget {budget:.0f} s)"
