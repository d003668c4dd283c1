"""The marked code blocks of docs/grids.md run as they are (the rules of tests/test_docs.py)."""

import contextlib
import io
from pathlib import Path

import torch
from test_docs import marked_blocks

ROOT = Path(__file__).resolve().parents[1]


def test_grids_page_blocks_run(tmp_path, monkeypatch):
    page = "docs/grids.md"
    blocks = marked_blocks((ROOT / page).read_text(), page)
    assert len(blocks) >= 2, f"{page} lost its runnable examples"
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "__docs__"}
    with torch.random.fork_rng(), contextlib.redirect_stdout(io.StringIO()):
        torch.manual_seed(0)
        for line, language, code in blocks:
            assert language == "python", f"{page}:{line}: only python blocks are run here"
            exec(compile(code, f"{page}:{line}", "exec"), namespace)
