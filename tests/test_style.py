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
