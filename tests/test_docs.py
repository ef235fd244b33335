"""Docs: every public name has a docstring; docs/api.md is generated from the current docstrings."""

import importlib.util
import inspect
from pathlib import Path

import hbmjax as hj

ROOT = Path(__file__).resolve().parent.parent


def test_every_public_name_documented():
    for name in hj.__all__:
        doc = inspect.getdoc(getattr(hj, name))
        assert doc and len(doc) >= 40, name


def test_api_reference_is_current():
    spec = importlib.util.spec_from_file_location("make_api", ROOT / "docs" / "_make_api.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert (ROOT / "docs" / "api.md").read_text() == mod.render(), "run: python docs/_make_api.py"


def test_guide_links_exist():
    guide = (ROOT / "docs" / "guide.md").read_text()
    for f in ("api.md", "robustness.md"):
        assert f in guide and (ROOT / "docs" / f).exists()
    for nb in ("01_paper_tour", "02_damping_study", "03_fitting", "04_your_own_nonlinearity", "05_hidden_responses"):
        assert nb in guide and (ROOT / "notebooks" / f"{nb}.ipynb").exists()
