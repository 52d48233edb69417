"""The API reference (docs/api.md) is complete and up to date."""

import importlib
import inspect
import os
import sys

import jaxsus

ROOT = os.path.join(os.path.dirname(__file__), "..")
sys.path.insert(0, os.path.join(ROOT, "docs"))

import make_api  # noqa: E402


def test_every_public_name_has_a_docstring():
    missing = []
    for mod in [jaxsus] + [importlib.import_module(f"jaxsus.{s}") for s in make_api.SUBPACKAGES]:
        for name in make_api.public(mod):
            obj = getattr(mod, name)
            if callable(obj) and not inspect.getdoc(obj):
                missing.append(f"{mod.__name__}.{name}")
    assert not missing, missing


def test_reference_lists_every_public_name_and_is_current():
    with open(os.path.join(ROOT, "docs", "api.md")) as fh:
        text = fh.read()
    for name in make_api.public(jaxsus):
        assert f"### `jaxsus.{name}`" in text, name
    assert text == make_api.render(), "docs/api.md is stale: run `make docs`"
