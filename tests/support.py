"""Helpers shared by several test modules (importable because pytest puts ``tests/`` on the
path: the folder is not a package)."""

from __future__ import annotations

import importlib.util
from pathlib import Path


def load_file(path, name: str | None = None):
    """Import the Python file ``path`` (a lesson's solutions, a benchmark script) as a module
    named ``name`` (default: the file's stem)."""
    path = Path(path)
    spec = importlib.util.spec_from_file_location(name or path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
