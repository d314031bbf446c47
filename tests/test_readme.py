"""The README's Python blocks run verbatim, so the README cannot drift from the code."""

import re
import runpy
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
BLOCKS = re.findall(r"^```python\n(.*?)^```$", README.read_text(), flags=re.S | re.M)


def test_the_readme_has_python_blocks():
    assert len(BLOCKS) >= 3


@pytest.mark.parametrize("index", range(len(BLOCKS)), ids=[f"block{i}" for i in range(len(BLOCKS))])
def test_readme_block_runs_verbatim(index, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # the blocks write under runs/readme/
    script = tmp_path / f"readme_block_{index}.py"  # a real file: TorchScript reads a class's source from it
    script.write_text(BLOCKS[index])
    runpy.run_path(str(script), run_name="__readme__")
    assert "Traceback" not in capsys.readouterr().err
