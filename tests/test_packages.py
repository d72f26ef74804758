"""The card's top-level packages import and are installed from this checkout."""
import importlib
import pathlib

import pytest


@pytest.mark.parametrize("name", ["master", "slave", "netem", "predict", "dashboards"])
def test_package_imports_from_checkout(name):
    module = importlib.import_module(name)
    root = pathlib.Path(__file__).resolve().parents[1]
    assert pathlib.Path(module.__file__).resolve().parent == root / name
