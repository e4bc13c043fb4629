"""Run a notebook of ``notebooks/`` top to bottom in a fresh kernel (quick settings)."""

import os
import pathlib

import nbformat
from nbclient import NotebookClient

NOTEBOOKS = pathlib.Path(__file__).resolve().parents[1] / "notebooks"


def run_notebook(name: str, timeout: int = 900):
    """Execute ``notebooks/<name>`` with ``STANCE_QUICK=1``; return the executed notebook."""
    path = NOTEBOOKS / name
    notebook = nbformat.read(path, as_version=4)
    os.environ["STANCE_QUICK"] = "1"
    try:
        NotebookClient(
            notebook,
            timeout=timeout,
            kernel_name="python3",
            resources={"metadata": {"path": str(NOTEBOOKS)}},
        ).execute()
    finally:
        os.environ.pop("STANCE_QUICK", None)
    return notebook
