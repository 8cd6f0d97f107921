"""Every Python snippet of the README and the documentation runs as written."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def snippets():
    found = []
    readme = (ROOT / "README.md").read_text()
    for i, block in enumerate(re.findall(r"```python\n(.+?)\n```", readme, re.S)):
        found.append(pytest.param(block, id=f"README-{i}"))
    for page in sorted((ROOT / "docs").glob("*.rst")):
        text = page.read_text()
        blocks = re.findall(r"\.\. code-block:: python\n\n((?:(?:    .*)?\n)+)", text)
        for i, block in enumerate(blocks):
            code = "\n".join(line[4:] for line in block.splitlines())
            found.append(pytest.param(code, id=f"{page.stem}-{i}"))
    return found


def test_the_documentation_has_snippets():
    ids = [p.id for p in snippets()]
    assert "README-0" in ids and "user_guide-0" in ids and "index-0" in ids


@pytest.mark.slow
@pytest.mark.parametrize("code", snippets())
def test_snippet_runs(code, tmp_path):
    """As a user runs it: saved as a file, ``python snippet.py`` (a LocalCluster's
    worker processes re-import the main module, so a snippet that starts one
    needs its ``if __name__ == "__main__":``; exec inside pytest did not see that)."""
    script = tmp_path / "snippet.py"
    script.write_text(code)
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    done = subprocess.run(
        [sys.executable, str(script)], cwd=tmp_path, env=env, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr[-3000:]
