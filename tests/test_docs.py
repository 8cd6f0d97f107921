"""Every public name is documented with a runnable example and listed in the API page."""

import inspect
from pathlib import Path

import pytest

import sknhgp

API = (Path(__file__).resolve().parents[1] / "docs" / "api.rst").read_text()


def public_names():
    for name in sknhgp.__all__:
        obj = getattr(sknhgp, name)
        if inspect.ismodule(obj):
            for sub in obj.__all__:
                yield f"{name}.{sub}", getattr(obj, sub)
        else:
            yield name, obj


@pytest.mark.parametrize(
    "name, obj", list(public_names()), ids=lambda v: v if isinstance(v, str) else ""
)
def test_public_name_has_examples_and_an_api_entry(name, obj):
    doc = inspect.getdoc(obj) or ""
    assert "Examples\n--------" in doc and ">>> " in doc, f"{name} has no Examples section"
    assert f"   {name}\n" in API, f"{name} is missing from docs/api.rst"
