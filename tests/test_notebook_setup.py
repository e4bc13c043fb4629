"""Every notebook sets PJRT_NPROC=1 in its first code cell (docs/troubleshooting.md), and the
notebooks written by ``notebooks/make_*.py`` are what those scripts write (their cells' sources)."""

import pathlib
import runpy
import shutil

import nbformat
import pytest

NOTEBOOKS = pathlib.Path(__file__).resolve().parents[1] / "notebooks"
SETTING = 'os.environ.setdefault("PJRT_NPROC", "1")'


def code_sources(notebook) -> list[str]:
    return [cell.source for cell in notebook.cells if cell.cell_type == "code"]


@pytest.mark.parametrize("path", sorted(NOTEBOOKS.glob("*.ipynb")), ids=lambda p: p.stem)
def test_first_code_cell_sets_one_pool_thread_before_jax(path):
    first = code_sources(nbformat.read(path, as_version=4))[0].splitlines()
    at = [i for i, line in enumerate(first) if line.startswith(SETTING)]
    assert at, first
    before = first[: at[0]]
    imports_jax = [line for line in before if "jax" in line or "fit" in line.split()]
    assert not imports_jax, before


@pytest.mark.parametrize("script", sorted(NOTEBOOKS.glob("make_*.py")), ids=lambda p: p.stem)
def test_generated_notebooks_match_their_generator(script, tmp_path):
    copy = tmp_path / script.name
    shutil.copy(script, copy)
    runpy.run_path(str(copy), run_name="__main__")
    written = list(tmp_path.glob("*.ipynb"))
    assert len(written) == 1, written
    fresh = nbformat.read(written[0], as_version=4)
    kept = nbformat.read(NOTEBOOKS / written[0].name, as_version=4)
    cells = lambda notebook: [(c.cell_type, c.source) for c in notebook.cells]  # noqa: E731
    assert cells(fresh) == cells(kept)
