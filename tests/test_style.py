"""Style and static checks that run in make test: ruff (pyflakes + pycodestyle, settings in pyproject.toml) over
every Python file of the project. A merge that leaves an undefined name or an unused import fails here."""
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_ruff_finds_nothing():
    r = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", "."], cwd=REPO, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]


def test_ruff_reports_an_undefined_name(tmp_path):
    """The check itself works: a file with an undefined name fails it (so a broken configuration cannot pass)."""
    bad = tmp_path / "bad.py"
    bad.write_text("def f():\n    return undefined_name\n")
    r = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", "--config", str(REPO / "pyproject.toml"),
                        str(bad)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "F821" in r.stdout, r.stdout + r.stderr


# ------------------------------------------------------------------------------------------------------- mypy

def _mypy(*args: str, cwd: Path = REPO) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mypy", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=900)


def test_mypy_finds_nothing():
    """mypy over the packages listed in pyproject.toml ([tool.mypy] files): strict on reference/ and protocols/,
    default elsewhere. The incremental cache (.mypy_cache) makes a second run take seconds."""
    r = _mypy()
    assert r.returncode == 0 and "Success: no issues found" in r.stdout, r.stdout[-6000:] + r.stderr[-2000:]


def test_mypy_is_strict_on_reference(tmp_path):
    """The check itself works and the strict layers are strict: an unannotated function in reference/ fails it, the
    same function in bench/ (default mode) passes."""
    cfg = REPO / "pyproject.toml"
    for pkg in ("reference", "bench"):
        (tmp_path / pkg).mkdir()
        (tmp_path / pkg / "__init__.py").write_text("")
        (tmp_path / pkg / "probe.py").write_text("def f(x):\n    return x\n")
    strict = _mypy("--config-file", str(cfg), "--no-incremental", "reference/probe.py", cwd=tmp_path)
    assert strict.returncode == 1 and "[no-untyped-def]" in strict.stdout, strict.stdout + strict.stderr
    default = _mypy("--config-file", str(cfg), "--no-incremental", "bench/probe.py", cwd=tmp_path)
    assert default.returncode == 0, default.stdout + default.stderr


# ------------------------------------------------------------------------------------------------ clang-format

# Files left unformatted for now (none: every hand-written C file follows .clang-format).
CLANG_FORMAT_PENDING: set[str] = set()


def hand_written_c() -> list[Path]:
    """The hand-written C of firmware/: not generated files (*_gen.*, a GENERATED banner, golden fixtures)."""
    out = []
    for p in sorted((REPO / "firmware").rglob("*.[ch]")):
        rel = p.relative_to(REPO).as_posix()
        if "_gen." in p.name or rel.startswith("firmware/tests/golden/") or rel in CLANG_FORMAT_PENDING:
            continue
        with p.open(errors="replace") as f:
            if "GENERATED" in f.readline():
                continue
        out.append(p)
    return out


def _clang_format(*args: str) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).with_name("clang-format")      # the pinned wheel in the venv (pyproject dev deps)
    return subprocess.run([str(exe), *args], cwd=REPO, capture_output=True, text=True, timeout=300)


def test_clang_format_finds_nothing():
    files = hand_written_c()
    assert len(files) > 50 and all(p.exists() for p in (REPO / f for f in CLANG_FORMAT_PENDING))
    r = _clang_format("--dry-run", "-Werror", "--style=file", *map(str, files))
    assert r.returncode == 0, r.stderr[-6000:]


def test_clang_format_reports_a_braceless_if(tmp_path):
    """The committed .clang-format is the one used and it asks for braces on every if body."""
    bad = tmp_path / "bad.c"
    bad.write_text("int f(int x)\n{\n    if (x) return 1;\n    return 0;\n}\n")
    r = _clang_format("--dry-run", "-Werror", f"--style=file:{REPO / '.clang-format'}", str(bad))
    assert r.returncode != 0 and "bad.c:3" in r.stderr, r.stderr


# --------------------------------------------------------------------------------------------- function length

MAX_LINES = 100
# Owned by other branches right now (issue 12 / "Navigation that generalises"); removed from here when they land.
LONG_PENDING: set[str] = set()


def long_python_functions(root: Path = REPO) -> list[str]:
    import ast
    out = []
    for pkg in ("common", "protocols", "reference", "bench", "calibration", "hil", "pyranav"):
        for p in sorted((root / pkg).rglob("*.py")):
            for node in ast.walk(ast.parse(p.read_text(), str(p))):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    n = node.end_lineno - node.lineno + 1
                    if n > MAX_LINES:
                        out.append(f"{p.relative_to(root).as_posix()}:{node.name} ({n} lines)")
    return out


def long_c_functions(files: list[Path], root: Path = REPO) -> list[str]:
    """Function bodies in the house style: the signature, then '{' and '}' alone in column 0."""
    out = []
    for p in files:
        lines = p.read_text(errors="replace").split("\n")
        i = 0
        while i < len(lines):
            if lines[i] == "{" and i > 0 and lines[i - 1].rstrip().endswith(")"):
                start = i - 1
                while start > 0 and lines[start - 1].strip() and not lines[start - 1].startswith("#") \
                        and not lines[start - 1].rstrip().endswith((";", "}", "*/")):
                    start -= 1
                end = i
                while end < len(lines) and lines[end] != "}":
                    end += 1
                if end - start + 1 > MAX_LINES:
                    out.append(f"{p.relative_to(root).as_posix()}: {lines[start].split('(')[0]} "
                               f"({end - start + 1} lines)")
                i = end
            i += 1
    return out


def test_no_hand_written_function_is_longer_than_100_lines():
    py = [f for f in long_python_functions() if f.split(" (")[0] not in LONG_PENDING]
    c_files = [p for p in hand_written_c() if "/tests/" not in p.relative_to(REPO).as_posix()]
    assert py == [] and long_c_functions(c_files) == [], (py, long_c_functions(c_files))


def test_the_length_check_finds_a_long_function(tmp_path):
    body = "".join(f"    x += {k};\n" for k in range(MAX_LINES))
    src = tmp_path / "long.c"
    src.write_text(f"static int f(int x)\n{{\n{body}    return x;\n}}\n")
    (tmp_path / "bench").mkdir()
    (tmp_path / "bench" / "long.py").write_text("def g(x):\n" + "".join(f"    x += {k}\n" for k in range(MAX_LINES)))
    assert long_python_functions(tmp_path) == ["bench/long.py:g (101 lines)"]
    assert long_c_functions([src], tmp_path) == ["long.c: static int f (104 lines)"]
