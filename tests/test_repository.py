"""The README's commands are the ones CI runs."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def readme_command(heading):
    readme = (ROOT / "README.md").read_text()
    block = re.search(heading + r".*?```bash\n(.+?)\n```", readme, re.S)
    assert block, f"README lost its command after {heading!r}"
    return block.group(1).strip()


@pytest.mark.parametrize("heading", ["Run the tests", "Build the documentation"])
def test_ci_runs_exactly_the_readme_commands(heading):
    assert readme_command(heading) in (ROOT / ".ci" / "run").read_text().splitlines()
