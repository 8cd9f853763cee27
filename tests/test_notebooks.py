"""Every notebook runs top to bottom in its small mode (FMOMR_SMALL=1), as CI does."""

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).parent.parent / "notebooks").glob("*.ipynb"))
# Behind the slow marker: its small mode compiles a search of its own (about 40 s on 2 cores),
# past what the default suite can take; tests/test_falsify.py covers the same code.
SLOW = {"04_falsification.ipynb"}
# Behind the extended marker (CI runs them after the default suite): 18 to 90 s each on 2 cores.
# tests/test_explore.py checks the explorer itself in the default suite.
EXTENDED = {"00_explore.ipynb", "01_paper_walkthrough.ipynb", "02_settling_bound_monte_carlo.ipynb", "03_gradient_tuning.ipynb",
            "05_laws.ipynb"}
MARKS = {**{name: pytest.mark.slow for name in SLOW}, **{name: pytest.mark.extended for name in EXTENDED}}
PARAMS = [pytest.param(p, id=p.name, marks=MARKS[p.name]) if p.name in MARKS else pytest.param(p, id=p.name)
          for p in NOTEBOOKS]


@pytest.mark.parametrize("path", PARAMS)
def test_notebook_runs(path, monkeypatch):
    monkeypatch.setenv("FMOMR_SMALL", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(path, as_version=4)
    for cell in nb.cells:  # committed notebooks carry no outputs
        if cell.cell_type == "code":
            assert not cell.get("outputs"), f"{path.name}: strip outputs before committing"
    NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}).execute()


def test_notebooks_exist():
    names = {p.name for p in NOTEBOOKS}
    assert names >= {"00_explore.ipynb", "01_paper_walkthrough.ipynb", "02_settling_bound_monte_carlo.ipynb",
                     "03_gradient_tuning.ipynb", "04_falsification.ipynb", "05_laws.ipynb"}
