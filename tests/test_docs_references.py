"""Every reference of README.md and docs/*.md points at something that exists.

Static checks, no import of the packages (fast):

- every relative Markdown link or image resolves to a file (relative to the page's folder);
- every repository path in a code span or a code block (a token that starts with ``kuramoto_env/``,
  ``ph_policy/``, ``train/``, ``experiments/``, ``benchmarks/``, ``tests/`` or ``docs/``, or is
  ``Makefile`` / ``pyproject.toml``) exists; ``tests/x.py::name`` checks the file, ``*`` and
  ``<name>`` are wildcards;
- every module run as ``python -m X`` (or ``torchrun ... -m X``) exists: a module file or a package
  with ``__main__.py`` under the repository, or an installed module; ``python -m X word`` with a
  repository module that has sub-commands names one of them;
- every dotted name of the packages in code (``train.closed_loop.closed_loop_rollout``) is a module
  of the repository, or a module followed by a name defined or imported at its top level (what
  comes after that name, a method or a field, is not checked);
- every ``::: dotted.name`` line of docs/api/*.md names a module of the repository or an object
  defined (or imported) at the top level of one.
"""

import ast
import importlib.util
import re
from functools import cache
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGES = sorted([ROOT / "README.md", *(ROOT / "docs").glob("*.md"), *(ROOT / "docs").glob("*/*.md")])
PREFIXES = (
    "kuramoto_env/",
    "ph_policy/",
    "train/",
    "experiments/",
    "benchmarks/",
    "tests/",
    "docs/",
)
FILES = ("Makefile", "pyproject.toml")

LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
FENCE = re.compile(r"^\s*(```|~~~)")
SPAN = re.compile(r"(`+)(.+?)\1")
PATH_TOKEN = re.compile(r"[A-Za-z0-9_./*<>:-]+")
RUN_MODULE = re.compile(
    r"(?:\bpython3?|\.venv/bin/python|\$\(PY\)|\btorchrun)(?=\s)[^\n`]*?\s-m\s+([A-Za-z_][\w.]*)"
    r"(?:[ \t]+([a-z][\w-]*))?"
)
API_LINE = re.compile(r"^:::\s+(\S+)\s*$")
DOTTED = re.compile(
    r"(?<![\w.\"'/])((?:kuramoto_env|ph_policy|train|experiments)(?:\.[A-Za-z_]\w*)+)(?![\w\"'/])"
)
NOT_PYTHON = (".md", ".py", ".json", ".pt", ".png", ".npz", ".yml", ".toml")


def split_code(text: str) -> tuple[str, list[str]]:
    """The page's prose (code blocks blanked) and its code: the blocks and the inline spans."""
    prose, code, inside = [], [], False
    for line in text.splitlines():
        if FENCE.match(line):
            inside = not inside
            prose.append("")
            continue
        if inside:
            code.append(line)
            prose.append("")
        else:
            prose.append(line)
    prose_text = "\n".join(prose)
    code += [m.group(2) for m in SPAN.finditer(prose_text)]
    return SPAN.sub(" ", prose_text), code


def broken_links(page: Path, prose: str, name: str) -> list[str]:
    broken = []
    for target in LINK.findall(prose):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith("#"):
            continue  # http:, mailto:, an anchor of the same page
        path = target.split("#", 1)[0]
        if path and not (page.parent / path).exists():
            broken.append(f"{name}: link to {target} (no such file)")
    return broken


def repo_paths(code: list[str]) -> set[str]:
    """The tokens of the code that look like paths into the repository."""
    found = set()
    for chunk in code:
        for token in PATH_TOKEN.findall(chunk):
            token = token.split("::", 1)[0].rstrip(".:,")
            if token in FILES or token.startswith(PREFIXES):
                found.add(token)
    return found


def path_exists(token: str) -> bool:
    pattern = re.sub(r"<[^>]*>", "*", token)
    if "*" in pattern:
        return any(ROOT.glob(pattern.rstrip("/")))
    return (ROOT / pattern).exists()


@cache
def module_file(dotted: str) -> Path | None:
    """The source file of the repository's module ``dotted`` (a package's ``__init__.py``)."""
    base = ROOT.joinpath(*dotted.split("."))
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


@cache
def subcommands(module: str) -> frozenset[str] | None:
    """The sub-commands of the repository's command-line module (``None``: it has none).

    Read statically: the string literals of the Python files of its package (its folder, or the
    folder of the module's file) when one of them calls ``add_subparsers``.
    """
    base = ROOT.joinpath(*module.split("."))
    folder = base if base.is_dir() else base.parent
    sources = [p.read_text() for p in folder.glob("*.py")]
    if not any("add_subparsers" in s for s in sources):
        return None
    return frozenset(m for s in sources for m in re.findall(r"[\"']([a-z][\w-]*)[\"']", s))


def runnable(module: str) -> bool:
    base = ROOT.joinpath(*module.split("."))
    if base.with_suffix(".py").is_file() or (base / "__main__.py").is_file():
        return True
    if module_file(module.split(".")[0]) is not None:
        return False  # one of the repository's packages, but no such module (or no __main__)
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


@cache
def top_level_names(path: Path) -> frozenset[str]:
    names = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            names.add(node.name)
        elif isinstance(node, ast.Assign):
            names |= {t.id for t in node.targets if isinstance(t, ast.Name)}
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names.add(node.target.id)
        elif isinstance(node, ast.ImportFrom | ast.Import):
            names |= {(a.asname or a.name).split(".")[0] for a in node.names}
    return frozenset(names)


def api_target_exists(dotted: str) -> bool:
    if module_file(dotted) is not None:
        return True
    parts = dotted.split(".")
    for cut in range(len(parts) - 1, 0, -1):
        path = module_file(".".join(parts[:cut]))
        if path is not None:
            return parts[cut] in top_level_names(path) and cut == len(parts) - 1
    return False


def dotted_exists(dotted: str) -> bool:
    """A module of the repository, or one followed by a name defined at its top level."""
    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        path = module_file(".".join(parts[:cut]))
        if path is not None:
            return cut == len(parts) or parts[cut] in top_level_names(path)
    return False


def test_pages_exist():
    assert (ROOT / "README.md") in PAGES and len(PAGES) > 5


def test_every_reference_resolves():
    broken = []
    for page in PAGES:
        text = page.read_text()
        prose, code = split_code(text)
        name = str(page.relative_to(ROOT))
        broken += broken_links(page, prose, name)
        broken += [
            f"{name}: path {token} (no such file or folder)"
            for token in sorted(repo_paths(code))
            if not path_exists(token)
        ]
        for module, command in sorted(set(RUN_MODULE.findall(text))):
            if not runnable(module):
                broken.append(f"{name}: python -m {module} (no such module)")
            elif command and module_file(module.split(".")[0]) is not None:
                known = subcommands(module)
                if known is not None and command not in known:
                    broken.append(f"{name}: python -m {module} {command} (no such sub-command)")
        broken += [
            f"{name}: {dotted} (no such module or name)"
            for dotted in sorted({d for chunk in code for d in DOTTED.findall(chunk)})
            if not dotted.endswith(NOT_PYTHON) and not dotted_exists(dotted)
        ]
        if page.parent.name == "api":
            broken += [
                f"{name}: ::: {m.group(1)} (nothing of that name)"
                for m in map(API_LINE.match, text.splitlines())
                if m and not api_target_exists(m.group(1))
            ]
    assert not broken, "broken references in the documentation:\n" + "\n".join(broken)


def test_the_checks_catch_what_they_should(tmp_path):
    assert runnable("train") and runnable("experiments.study") and runnable("pytest")
    assert not runnable("train.results") and not runnable("experiments.nothing")
    assert api_target_exists("kuramoto_env.tasks") and api_target_exists("kuramoto_env.tasks.Task")
    assert not api_target_exists("kuramoto_env.network") and not api_target_exists("train.rollout")
    assert dotted_exists("train.closed_loop.closed_loop_rollout") and dotted_exists(
        "kuramoto_env.TASKS"
    )
    assert not dotted_exists("train.rollout.closed_loop_rollout") and not dotted_exists(
        "train.study"
    )
    assert DOTTED.findall("cfg.train.x, kuramoto_env.tasks.get_task(1) and 'train.x'") == [
        "kuramoto_env.tasks.get_task"
    ]
    assert path_exists("docs/figures/closed_loop_*.png") and not path_exists("train/rollout.py")
    assert repo_paths(["python benchmarks/scale.py --sizes 64", "tests/test_swing.py::test_x"]) == {
        "benchmarks/scale.py",
        "tests/test_swing.py",
    }
    (tmp_path / "there.md").write_text("")
    links = "[a](missing.md) [b](https://x.org) [c](#here) ![d](there.md#top)"
    assert broken_links(tmp_path / "p.md", links, "p.md") == [
        "p.md: link to missing.md (no such file)"
    ]
    assert RUN_MODULE.findall("`python -m train direct` and\n$(PY) -m experiments.grid.droop") == [
        ("train", "direct"),
        ("experiments.grid.droop", ""),
    ]
    assert {"direct", "rl", "eval", "demo"} <= subcommands("train")
    assert "results" not in subcommands("train") and "results" in subcommands("experiments.study")
