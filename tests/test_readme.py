"""README.md tells the truth: it starts with the two commands, every ```python block in it
is a complete program that runs as it stands, and every CLI line it shows parses."""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from droneswarm.cli.main import build_parser

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()
BLOCKS = re.findall(r"```python\n(.*?)```", README, re.S)


def test_readme_starts_with_the_two_commands() -> None:
    first = re.search(r"```\n(.*?)```", README, re.S)
    assert first is not None
    lines = [ln.split("#")[0].strip() for ln in first.group(1).strip().splitlines()]
    assert lines == ["make demo", "make test"]


def test_readme_has_python_examples() -> None:
    assert len(BLOCKS) >= 3


@pytest.mark.timeout(180)
@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_readme_python_block_runs_as_written(index: int, tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.run([sys.executable, "-c", BLOCKS[index]], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=170, check=False)
    assert p.returncode == 0, f"README block {index} failed:\n{BLOCKS[index]}\n{p.stderr}"
    assert p.stdout.strip(), "a README example should print what it shows"


def test_readme_cli_lines_parse() -> None:
    """Every `droneswarm ...` line of the CLI section is accepted by the parser."""
    section = README.partition("## The CLI")[2].partition("\n## ")[0]
    block = re.search(r"```\n(.*?)```", section, re.S)
    assert block is not None
    parser = build_parser()
    n = 0
    for line in block.group(1).splitlines():
        line = line.split("  #")[0].strip()
        if not line.startswith("droneswarm ") or "[" in line or "|" in line \
                or "--version" in line:
            continue
        parser.parse_args(shlex.split(line)[1:])
        n += 1
    assert n >= 5
