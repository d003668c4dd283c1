"""The marked code blocks of README.md and docs/*.md run as they are.

A block is marked by the line ``<!-- test: run -->`` right before its opening fence. Marked
```` ```python ```` blocks of one page run in the page's order in one namespace (a block may use what
an earlier one defined, as a reader would); marked ```` ```bash ```` blocks run line by line as
commands (``python`` is this interpreter). Each page runs in its own temporary working folder,
with the global RNG seeded and restored afterwards.
"""

import contextlib
import io
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
MARKER = "<!-- test: run -->"
FENCE = re.compile(r"^```(python|bash)\s*$")
PAGES = {
    "README.md": 3,
    "docs/env.md": 5,
    "docs/ph_policy.md": 2,
    "docs/policies.md": 6,
    "docs/rl.md": 1,
    "docs/tasks.md": 1,
}
"""Each page and the least number of marked blocks it must hold."""


def marked_blocks(text: str, name: str = "page") -> list[tuple[int, str, str]]:
    """``(line number of the fence, language, code)`` of every marked block, in order."""
    lines = text.splitlines()
    blocks = []
    for i, line in enumerate(lines):
        if line.strip() != MARKER:
            continue
        match = FENCE.match(lines[i + 1]) if i + 1 < len(lines) else None
        if match is None:
            raise AssertionError(
                f"{name}:{i + 1}: {MARKER} is not followed by ```python or ```bash"
            )
        end = next((j for j in range(i + 2, len(lines)) if lines[j].startswith("```")), None)
        if end is None:
            raise AssertionError(f"{name}:{i + 2}: unclosed code block")
        blocks.append((i + 2, match.group(1), "\n".join(lines[i + 2 : end]) + "\n"))
    return blocks


def test_marker_parsing():
    text = (
        f"a\n{MARKER}\n```python\nx = 1\n```\n```python\nnot run\n```\n"
        f"{MARKER}\n```bash\npython -V\n```\n"
    )
    assert marked_blocks(text) == [(3, "python", "x = 1\n"), (10, "bash", "python -V\n")]
    with pytest.raises(AssertionError, match="not followed"):
        marked_blocks(f"{MARKER}\n\n```python\nx = 1\n```\n")


def _run_bash(code: str, where: str) -> None:
    for line in code.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        args = shlex.split(line)
        if args[0] == "python":
            args[0] = sys.executable
        done = subprocess.run(args, capture_output=True, text=True)
        assert done.returncode == 0, f"{where}: {line}\n{done.stderr[-2000:]}"


@pytest.mark.parametrize("page", sorted(PAGES))
def test_marked_blocks_run(page, tmp_path, monkeypatch):
    path = ROOT / page
    blocks = marked_blocks(path.read_text(), page)
    assert len(blocks) >= PAGES[page], f"{page} lost its runnable examples"
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("PYTHONPATH", str(ROOT))
    namespace: dict = {"__name__": "__docs__"}
    with torch.random.fork_rng(), contextlib.redirect_stdout(io.StringIO()):
        torch.manual_seed(0)
        for line, language, code in blocks:
            if language == "bash":
                _run_bash(code, f"{page}:{line}")
            else:
                exec(compile(code, f"{page}:{line}", "exec"), namespace)  # noqa: S102
