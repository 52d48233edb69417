"""The notebooks run end to end (small sizes: JAXSUS_SMOKE=1)."""

import pathlib
import runpy

import pytest

NOTEBOOKS = sorted((pathlib.Path(__file__).parent.parent / "notebooks").glob("*.py"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_runs(path, monkeypatch, capsys):
    monkeypatch.setenv("JAXSUS_SMOKE", "1")
    runpy.run_path(str(path), run_name="__main__")
    out = capsys.readouterr().out
    assert "mean RMS body acceleration" in out


def test_readme_python_example_runs(capsys):
    readme = (pathlib.Path(__file__).parent.parent / "README.md").read_text()
    blocks = readme.split("```python\n")[1:]
    assert blocks, "README has no python example"
    code = blocks[0].split("```")[0]
    exec(compile(code, "README.md", "exec"), {})
    assert "d/dC_base" in capsys.readouterr().out
