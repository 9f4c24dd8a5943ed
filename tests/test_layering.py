"""The house plan's import rules (README "Architecture", ../shared/DESIGN.md): dependencies point down only.

    hil -> bench / calibration -> reference -> protocols -> common;  pyranav/ (the CLI) on top of everything.

Every import of every project module is read from its source with ast (a lazy import inside a function or a
TYPE_CHECKING import counts too, nothing is imported), and library code is checked not to raise the CLI's
UsageError. A test on a small made-up tree shows the checker finds each kind of violation."""
from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("common", "protocols", "reference", "bench", "calibration", "hil", "pyranav")

# package -> the project packages it may import (itself always allowed); None: any
ALLOWED: dict[str, set[str] | None] = {
    "common": set(),
    "protocols": {"common"},
    "reference": {"protocols", "common"},
    "bench": {"calibration", "reference", "protocols", "common"},     # bench/ and calibration/: one floor
    "calibration": {"bench", "reference", "protocols", "common"},
    "hil": {"bench", "calibration", "reference", "protocols", "common"},
    "pyranav": None,
}


# Known violations in files the lead is editing right now (issue 12): (file, start of the message); an entry is
# removed when its file is fixed (a stale entry fails the test).
PENDING: set[tuple[str, str]] = set()   # (file, violation) accepted for now; none left


def _pending(v: str, entries=PENDING) -> bool:
    file, _, what = v.split(":", 2)
    return any(file == f and what.strip().startswith(w) for f, w in entries)


def _module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(root: Path, path: Path, tree: ast.AST) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import in the file, relative ones resolved."""
    mod = _module_name(root, path)
    pkg = mod.split(".") if path.name == "__init__.py" else mod.split(".")[:-1]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg[:len(pkg) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            out.append((node.lineno, name))
            # `from pkg import sub` imports pkg.sub: name it, so `from pyranav import cli` is caught
            out += [(node.lineno, f"{name}.{a.name}") for a in node.names]
    return out


def _is_library(root: Path, path: Path) -> bool:
    rel = path.relative_to(root)
    return rel.parts[0] != "pyranav" and path.name != "cli.py" and not path.name.endswith("_cli.py")


def _raises_usage_error(tree: ast.AST) -> list[int]:
    lines = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Raise) and node.exc is not None:
            exc = node.exc.func if isinstance(node.exc, ast.Call) else node.exc
            name = exc.id if isinstance(exc, ast.Name) else exc.attr if isinstance(exc, ast.Attribute) else ""
            if name == "UsageError":
                lines.append(node.lineno)
    return lines


def violations(root: Path) -> list[str]:
    """Every broken rule under root, one line each: 'file:line: what'."""
    found = []
    for top in PACKAGES:
        for path in sorted((root / top).rglob("*.py")):
            tree = ast.parse(path.read_text(), str(path))
            rel = path.relative_to(root)
            allowed = ALLOWED[top]
            for line, name in _imports(root, path, tree):
                target = name.split(".")[0]
                if target not in PACKAGES or target == top:
                    continue
                if target == "pyranav":
                    found.append(f"{rel}:{line}: imports {name}: only pyranav/ assembles the CLI")
                elif allowed is not None and target not in allowed:
                    found.append(f"{rel}:{line}: {top}/ imports {name} ({top}/ may import only "
                                 f"{', '.join(sorted(allowed)) or 'nothing of the project'})")
            if _is_library(root, path):
                found += [f"{rel}:{line}: library code raises UsageError (a CLI error: raise a UserError)"
                          for line in _raises_usage_error(tree)]
    return found


def test_the_project_keeps_the_import_rules():
    found = violations(REPO)
    assert [v for v in found if not _pending(v)] == []
    # a pending entry that no longer matches anything is stale: remove it
    assert {e for e in PENDING if not any(_pending(v, {e}) for v in found)} == set()


def test_the_checker_finds_each_kind_of_violation(tmp_path):
    files = {
        "common/a.py": "from protocols import spec\n",                        # common imports nothing
        "protocols/b.py": "def f():\n    import reference.ekf\n",             # lazy, still up
        "reference/c.py": "from ..bench import recording\n",                  # relative, resolved
        "bench/d.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from hil.scenario import S\n",
        "calibration/e.py": "import hil.run\n",
        "hil/f.py": "from pyranav import cli\n",
        "bench/g.py": "from common.errors import UsageError\ndef f():\n    raise UsageError('x')\n",
        "bench/h_cli.py": "from common.errors import UsageError\ndef f():\n    raise UsageError('x')\n",   # allowed
        "reference/ok.py": "import numpy\nfrom protocols import spec\nfrom common import errors\n",
        "pyranav/cli.py": "from hil import cli\n",                            # the top may import anything
    }
    for top in PACKAGES:
        (tmp_path / top).mkdir()
        (tmp_path / top / "__init__.py").write_text("")
    for rel, text in files.items():
        (tmp_path / rel).write_text(text)
    got = violations(tmp_path)
    where = sorted({v.split(":")[0] for v in got})
    assert where == ["bench/d.py", "bench/g.py", "calibration/e.py", "common/a.py", "hil/f.py", "protocols/b.py",
                     "reference/c.py"], got
    assert any("reference/c.py:1: reference/ imports bench.recording" in v for v in got), got
    assert any("bench/g.py:3: library code raises UsageError" in v for v in got), got
