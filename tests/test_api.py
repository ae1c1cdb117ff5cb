"""The public surface is what docs/api.md documents: two levels, every argument described."""

import inspect
import os
import re

import difflight as dl

API_DOC = os.path.join(os.path.dirname(__file__), "..", "docs", "api.md")


def _documented() -> dict[str, set[str]]:
    """The names each section of docs/api.md lists in backticks (in tables and prose)."""
    text = open(API_DOC, encoding="utf-8").read()
    sections = dict(re.findall(r"^## `(difflight(?:\.ops)?)`\n(.*?)(?=^## |\Z)", text, re.S | re.M))
    names = {}
    for module, body in sections.items():
        found = set()
        for row in re.findall(r"^\| (.*?) \|", body, re.M):  # a table's first column
            found |= set(re.findall(r"`([A-Za-z_][A-Za-z0-9_]*)`", row))
        for line in re.findall(r"^(?:Images|Names|Also): (.*?)(?=\n\n|\Z)", body, re.S | re.M):  # the lists in prose
            found |= set(re.findall(r"`([A-Za-z_][A-Za-z0-9_]*)`", line))
        names[module] = found
    return names


def test_documented_api_is_what_init_exports():
    doc = _documented()
    assert doc["difflight"] == set(dl.__all__)
    assert doc["difflight.ops"] == set(dl.ops.__all__)
    for module in (dl, dl.ops):
        for name in module.__all__:
            assert hasattr(module, name), f"{module.__name__}.{name} is in __all__ but not defined"


def test_every_argument_of_the_api_is_documented():
    missing = []
    for module in (dl, dl.ops):
        for name in module.__all__:
            obj = getattr(module, name)
            if inspect.ismodule(obj) or not callable(obj) or isinstance(obj, type) and issubclass(obj, Exception):
                continue
            doc = inspect.getdoc(obj) or ""
            params = [p for p in inspect.signature(obj).parameters if p not in ("self", "args", "kwargs", "kw")]
            missing += [f"{module.__name__}.{name}({p})" for p in params if not re.search(rf"\b{p}\b", doc)]
            if not doc:
                missing.append(f"{module.__name__}.{name}: no docstring")
    assert not missing, missing


def test_version_is_the_installed_distribution():
    from importlib import metadata

    assert dl.__version__ == metadata.version("difflight")
