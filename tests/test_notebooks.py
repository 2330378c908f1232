"""The walkthrough notebooks: stored without outputs, thin over the library, and executable.

Each notebook in ``notebooks/`` is executed end to end with nbclient on the ``python3`` kernel (the
kernelspec's ``python`` resolves to this interpreter, checked below and again inside every
executed kernel) with its own small default settings (``QUICK = True``). The stored files must
carry no outputs, so that diffs stay readable and no stale result is ever shown as current.
"""

from __future__ import annotations

import re
import sys
import time
from pathlib import Path

import nbformat
import pytest

NB_DIR = Path(__file__).resolve().parent.parent / "notebooks"
NOTEBOOKS = (
    "01_lie_and_lift",
    "02_bearing_rigidity",
    "03_attitude_relaxation",
    "04_formation_control",
    "05_mpc_horizon_study",
    "06_convex_vs_ipopt",
)
#: Seconds any single cell may take (the slowest cell takes about 15 s on 2 loaded cores).
CELL_TIMEOUT = 240
#: Marker printed by the cell the test appends, followed by the kernel's interpreter.
EXE_MARKER = "kernel-python:"


def read(name: str) -> nbformat.NotebookNode:
    return nbformat.read(NB_DIR / f"{name}.ipynb", as_version=4)


def code_sources(nb: nbformat.NotebookNode) -> list[str]:
    return [c.source for c in nb.cells if c.cell_type == "code"]


def test_every_notebook_in_the_directory_is_tested():
    assert sorted(p.stem for p in NB_DIR.glob("*.ipynb")) == sorted(NOTEBOOKS)


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_stored_without_outputs(name):
    nb = read(name)
    nbformat.validate(nb)
    assert nb.metadata["kernelspec"]["name"] == "python3"
    for k, cell in enumerate(nb.cells):
        if cell.cell_type == "code":
            assert cell.outputs == [], f"{name}: cell {k} has stored outputs"
            assert cell.execution_count is None, f"{name}: cell {k} has an execution count"
        assert not cell.get("attachments"), f"{name}: cell {k} has attachments"


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_thin_over_the_library(name):
    """One parameter cell first (``QUICK = True``); trajopt does the work; no local functions."""
    nb = read(name)
    code = code_sources(nb)
    assert code, f"{name}: no code cells"
    assert re.search(r"^QUICK = True\b", code[0], re.M), f"{name}: first code cell lacks QUICK"
    assert not re.search(r"^\s*(import|from)\s", code[0], re.M), (
        f"{name}: the parameter cell should hold parameters only"
    )
    assert any(re.search(r"^from trajopt\b|^import trajopt\b", s, re.M) for s in code)
    for k, src in enumerate(code):
        assert not re.search(r"^\s*(def|class)\s", src, re.M), (
            f"{name}: code cell {k} defines a function or class; put logic in trajopt"
        )
    assert nb.cells[0].cell_type == "markdown" and nb.cells[0].source.startswith("# ")


def test_python3_kernel_resolves_to_this_interpreter(monkeypatch):
    from jupyter_client.manager import KernelManager

    monkeypatch.setenv("JUPYTER_PREFER_ENV_PATH", "1")  # the venv's kernelspec before ~/.local
    cmd = KernelManager(kernel_name="python3").format_kernel_cmd()
    assert Path(cmd[0]).resolve() == Path(sys.executable).resolve(), cmd


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_executes_end_to_end(name, monkeypatch):
    from nbclient import NotebookClient

    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("JUPYTER_PREFER_ENV_PATH", "1")  # the venv's kernelspec before ~/.local
    nb = read(name)
    nb.cells.append(nbformat.v4.new_code_cell(f"import sys\nprint({EXE_MARKER!r}, sys.executable)"))
    client = NotebookClient(
        nb,
        timeout=CELL_TIMEOUT,
        kernel_name="python3",
        resources={"metadata": {"path": str(NB_DIR)}},
    )
    t0 = time.perf_counter()
    client.execute()  # raises CellExecutionError, naming the cell, on any error
    elapsed = time.perf_counter() - t0
    for k, cell in enumerate(nb.cells):
        if cell.cell_type == "code":
            assert cell.execution_count is not None, f"{name}: cell {k} did not run"
            errors = [o for o in cell.outputs if o.output_type == "error"]
            assert not errors, f"{name}: cell {k} raised {errors[0].ename}"
    text = "".join(o.get("text", "") for o in nb.cells[-1].outputs)
    kernel_python = text.split(EXE_MARKER, 1)[1].strip()
    assert Path(kernel_python).resolve() == Path(sys.executable).resolve()
    print(f"{name}: {elapsed:.1f} s")
