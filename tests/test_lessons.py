"""The course notebooks: each runs top to bottom, carries no outputs, and matches its .py pair.

Every ``lessons/NN_*.ipynb`` is executed with nbclient in a kernel that runs **this** interpreter
(a kernelspec written for ``sys.executable``, not whatever ``python`` is on PATH), with
``PMPC_FAST=1`` and a fresh temporary working directory, so a lesson can find nothing relative to
the repository. A failing cell fails the test.
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import jupytext
import nbformat
import numpy as np
import pytest
from jupyter_client.kernelspec import KernelSpecManager
from jupyter_client.manager import KernelManager
from nbclient import NotebookClient

from pmpc_edu import USVParams, plots

LESSONS = Path(__file__).resolve().parents[1] / "lessons"
NOTEBOOKS = sorted(LESSONS.glob("[0-9][0-9]_*.ipynb"))
IDS = [nb.stem for nb in NOTEBOOKS]
CELL_TIMEOUT = 120  # s, per cell (nbclient)
LESSON_TIMEOUT = 300  # s, per lesson (pytest-timeout)


def test_lessons_exist_in_pairs():
    assert len(NOTEBOOKS) >= 2
    for nb in NOTEBOOKS:
        assert nb.with_suffix(".py").is_file(), f"{nb.name} has no jupytext .py pair"
    for py in LESSONS.glob("[0-9][0-9]_*.py"):
        assert py.with_suffix(".ipynb").is_file(), f"{py.name} has no .ipynb pair"


@pytest.fixture(scope="module")
def kernel_dir(tmp_path_factory):
    """A kernelspec directory whose ``python3`` kernel runs the current interpreter."""
    root = tmp_path_factory.mktemp("kernels")
    spec = {
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "pmpc_edu test kernel",
        "language": "python",
    }
    (root / "python3").mkdir()
    (root / "python3" / "kernel.json").write_text(json.dumps(spec))
    return root


def _probe_cell(workdir: Path):
    """A first cell asserting the kernel's interpreter, fast mode and working directory."""
    source = (
        "import os, sys\n"
        f"assert os.path.samefile(sys.executable, {sys.executable!r}), sys.executable\n"
        "assert os.environ.get('PMPC_FAST') == '1'\n"
        f"assert os.path.samefile(os.getcwd(), {str(workdir)!r}), os.getcwd()\n"
    )
    return nbformat.v4.new_code_cell(source)


@pytest.mark.timeout(LESSON_TIMEOUT)
@pytest.mark.parametrize("path", NOTEBOOKS, ids=IDS)
def test_lesson_executes(path, kernel_dir, tmp_path, monkeypatch):
    monkeypatch.setenv("PMPC_FAST", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(path, as_version=4)
    nb.cells.insert(0, _probe_cell(tmp_path))
    km = KernelManager(
        kernel_name="python3", kernel_spec_manager=KernelSpecManager(kernel_dirs=[str(kernel_dir)])
    )
    client = NotebookClient(
        nb,
        km=km,
        timeout=CELL_TIMEOUT,
        allow_errors=False,
        resources={"metadata": {"path": str(tmp_path)}},
    )
    client.execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.get("ename")]
    assert not errors
    assert list(tmp_path.iterdir()) == [], "a lesson must not write files into its working dir"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=IDS)
def test_notebook_committed_without_outputs(path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    for i, cell in enumerate(nb.cells):
        if cell.cell_type == "code":
            assert cell.outputs == [], f"cell {i} of {path.name} has outputs"
            assert cell.execution_count is None, f"cell {i} of {path.name} has an execution count"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=IDS)
def test_notebook_in_sync_with_py(path):
    ipynb = nbformat.read(path, as_version=4)
    py = jupytext.read(path.with_suffix(".py"))
    formats = ipynb.metadata.get("jupytext", {}).get("formats", "")
    assert "py:percent" in formats and "ipynb" in formats, "jupytext pairing metadata missing"
    assert ipynb.metadata["kernelspec"]["name"] == "python3"
    got = [(c.cell_type, c.source) for c in ipynb.cells]
    want = [(c.cell_type, c.source) for c in py.cells]
    assert got == want, f"{path.name} differs from its .py: run `jupytext --sync {path.name}`"


def test_fast_mode_reads_environment(monkeypatch):
    from pmpc_edu.exercises import by_mode, fast_mode

    for value, expected in [("1", True), ("TRUE", True), ("0", False), ("", False)]:
        monkeypatch.setenv("PMPC_FAST", value)
        assert fast_mode() is expected
        assert by_mode(full="long", fast="short") == ("short" if expected else "long")
    monkeypatch.delenv("PMPC_FAST")
    assert fast_mode() is False
    monkeypatch.setenv("PMPC_FAST", "maybe")
    with pytest.raises(ValueError, match="PMPC_FAST"):
        fast_mode()


# ---------------------------------------------------------------- the lessons' plot helpers


@pytest.fixture
def axes():
    fig, ax = plots.new_figure(1, 2)
    yield ax
    import matplotlib.pyplot as plt

    plt.close(fig)


def test_plot_trajectory_puts_north_on_the_horizontal_axis(axes):
    X = np.zeros((20, 6))
    X[:, 0] = np.linspace(0, 10, 20)  # north
    X[:, 1] = np.linspace(0, -3, 20)  # east
    X[:, 2] = 0.3
    plots.plot_trajectory(axes[0], X, arrows=5)
    line = axes[0].lines[0]
    np.testing.assert_allclose(line.get_xdata(), X[:, 0])
    np.testing.assert_allclose(line.get_ydata(), X[:, 1])
    quiver = axes[0].collections[0]
    np.testing.assert_allclose(quiver.U, np.cos(0.3))
    np.testing.assert_allclose(quiver.V, np.sin(0.3))
    assert "north" in axes[0].get_xlabel()
    with pytest.raises(ValueError, match="X"):
        plots.plot_trajectory(axes[1], np.zeros((5, 2)))


def test_plot_error_orders_reference_slope(axes):
    h = np.array([0.4, 0.2, 0.1])
    plots.plot_error_orders(axes[0], h, {"m": 3.0 * h**4}, orders={"m": 4})
    ref = axes[0].lines[1]
    np.testing.assert_allclose(ref.get_ydata(), 3.0 * h**4)  # passes through the data
    with pytest.raises(ValueError, match="errors"):
        plots.plot_error_orders(axes[1], h, {"m": [1.0, 2.0]})


def test_plot_thruster_layout_title_is_the_force(axes):
    p = USVParams(25, 3.75, 10, 40, 5, 1.2, 0.6)
    plots.plot_thruster_layout(axes[0], p, F=-7.5 * np.ones(4))
    assert axes[0].get_title() == "(X, Y, N) = (-15 N, 15 N, 0 N m)"
    assert len(axes[0].patches) >= 5  # hull + four thrust arrows


def test_plot_velocities_draws_u_v_r(axes):
    t = np.arange(4) * 0.1
    X = np.arange(24.0).reshape(4, 6)
    plots.plot_velocities(axes[0], t, X)
    for line, col in zip(axes[0].lines, (3, 4, 5), strict=True):
        np.testing.assert_allclose(line.get_ydata(), X[:, col])


def test_no_lesson_reads_the_working_directory():
    for py in LESSONS.glob("[0-9][0-9]_*.py"):
        text = py.read_text()
        for forbidden in ("open(", "os.chdir", "sys.path", "Path("):
            assert forbidden not in text, f"{py.name} uses {forbidden}"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=IDS)
def test_exercises_are_registered_and_start_unanswered(path):
    from pmpc_edu.exercises import EXERCISES

    text = path.with_suffix(".py").read_text()
    lesson = path.name[:2]
    checked = re.findall(r'check\("(\d\d\.\d+)", (answer_\d+)', text)
    assert checked, f"{path.name} has no exercise"
    for key, var in checked:
        assert key.startswith(lesson + "."), f"{path.name} checks {key} of another lesson"
        assert key in EXERCISES, f"{key} is not registered in pmpc_edu.exercises"
        assert re.search(rf"^{var} = None  # your answer", text, re.M), f"{var} is not None"
    own = {k for k in EXERCISES if k.startswith(lesson + ".")}
    assert own == {key for key, _ in checked}, "every registered exercise appears in its lesson"
