"""The notebooks: each committed .ipynb matches its jupytext source and shows its figures.

Cheap (nothing is executed): `make notebooks-smoke` (CI) runs every notebook, and
`make notebooks` regenerates the .ipynb files from their sources.
"""

import pathlib

import jupytext
import pytest

ROOT = pathlib.Path(__file__).parent.parent
SOURCES = sorted((ROOT / "notebooks").glob("[0-9][0-9]_*.py"))


def _code_cells(nb):
    return [c.source.strip() for c in nb.cells if c.cell_type == "code"]


def test_there_are_notebooks():
    assert len(SOURCES) >= 5, [p.name for p in SOURCES]


@pytest.mark.parametrize("source", SOURCES, ids=lambda p: p.name)
def test_ipynb_in_sync_with_source(source):
    ipynb = source.with_suffix(".ipynb")
    assert ipynb.exists(), f"{ipynb.name} is missing: run `make notebooks`"
    from_py, from_ipynb = jupytext.read(source), jupytext.read(ipynb)
    assert _code_cells(from_ipynb) == _code_cells(from_py), (
        f"{ipynb.name} is out of date with {source.name}: run `make notebooks`")


@pytest.mark.parametrize("source", SOURCES, ids=lambda p: p.name)
def test_ipynb_has_outputs_and_figures(source):
    ipynb = source.with_suffix(".ipynb")
    if not ipynb.exists():
        pytest.fail(f"{ipynb.name} is missing: run `make notebooks`")
    nb = jupytext.read(ipynb)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert all(c.get("execution_count") for c in code), f"{ipynb.name}: not executed"
    outputs = [o for c in code for o in c.get("outputs", [])]
    errors = [o for o in outputs if o.get("output_type") == "error"]
    assert not errors, f"{ipynb.name}: a cell raised {errors[0].get('ename')}"
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert images, f"{ipynb.name} has no figure in its outputs: run `make notebooks`"


def test_readme_python_example_runs(capsys):
    readme = (ROOT / "README.md").read_text()
    blocks = readme.split("```python\n")[1:]
    assert blocks, "README has no python example"
    code = blocks[0].split("```")[0]
    exec(compile(code, "README.md", "exec"), {})
    assert "d/dC_base" in capsys.readouterr().out
