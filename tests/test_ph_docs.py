"""The Python blocks of docs/ph_policy.md marked runnable run as they are.

A block is marked by the line ``<!-- test: run -->`` right before its opening ```` ```python ````
fence. The marked blocks run in the order of the page in one namespace (a block may use what an
earlier one defined, as a reader would), in a temporary working folder, with the global RNG
seeded and restored afterwards.
"""

import contextlib
import io
import re
from pathlib import Path

import pytest
import torch

DOC = Path(__file__).resolve().parents[1] / "docs" / "ph_policy.md"
MARKER = "<!-- test: run -->"
FENCE = re.compile(r"^```python\s*$")


def marked_blocks(text: str) -> list[tuple[int, str]]:
    """``(line number of the fence, code)`` of every marked block, in order."""
    lines = text.splitlines()
    blocks = []
    for i, line in enumerate(lines):
        if line.strip() != MARKER:
            continue
        if i + 1 >= len(lines) or not FENCE.match(lines[i + 1]):
            raise AssertionError(f"{DOC.name}:{i + 1}: {MARKER} is not followed by ```python")
        end = next((j for j in range(i + 2, len(lines)) if lines[j].startswith("```")), None)
        if end is None:
            raise AssertionError(f"{DOC.name}:{i + 2}: unclosed ```python block")
        blocks.append((i + 2, "\n".join(lines[i + 2 : end]) + "\n"))
    return blocks


def test_marker_parsing():
    text = f"a\n{MARKER}\n```python\nx = 1\n```\n```python\nnot run\n```\n{MARKER}\n```python\ny = 2\n```\n"
    assert marked_blocks(text) == [(3, "x = 1\n"), (10, "y = 2\n")]
    with pytest.raises(AssertionError, match="not followed"):
        marked_blocks(f"{MARKER}\n\n```python\nx = 1\n```\n")


def test_marked_blocks_of_ph_policy_md_run(tmp_path, monkeypatch):
    blocks = marked_blocks(DOC.read_text())
    assert len(blocks) >= 6  # the overview, the bounds snippet and the four TorchRL blocks
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "__docs__"}
    with torch.random.fork_rng(), contextlib.redirect_stdout(io.StringIO()):
        torch.manual_seed(0)
        for line, code in blocks:
            exec(compile(code, f"{DOC.name}:{line}", "exec"), namespace)  # noqa: S102
