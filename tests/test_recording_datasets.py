"""The real walks in the repository (datasets/): the original bytes, the licence notice, found from anywhere."""

from __future__ import annotations

import hashlib
import json
import lzma
import os
import subprocess
import sys
from pathlib import Path

import pytest

from bench import datasets

REPO = Path(__file__).resolve().parent.parent


def test_decompressed_walks_are_the_original_bytes():
    """Every file listed in datasets/SHA256SUMS (the SHA-256 of the originals from ../shared/datasets at the time they
    were compressed) decompresses to exactly those bytes; the compressed set stays <= 5 MB."""
    sums = datasets.expected_sums()
    assert sorted(sums) == [f"openshoe/walk_100521_{k}.txt" for k in (2, 3, 30, 44)]
    total = 0
    for rel, want in sums.items():
        xz = REPO / "datasets" / (rel + ".xz")
        total += xz.stat().st_size
        assert hashlib.sha256(lzma.decompress(xz.read_bytes())).hexdigest() == want, rel
    assert total <= 5_000_000
    checks = datasets.verify(REPO / "datasets")
    assert [c["ok"] for c in checks] == [True] * 4 and all(c["path"].endswith(".xz") for c in checks)


def test_readme_carries_the_licence_and_attribution():
    text = (REPO / "datasets" / "README.md").read_text()
    for must in ("ISC", "Copyright (c) 2011 OpenShoe", "Isaac Skog", "John-Olof Nilsson", "KTH",
                 "Permission to use, copy, modify, and/or distribute this software for any",
                 "THE SOFTWARE IS PROVIDED \"AS IS\" AND THE AUTHOR DISCLAIMS ALL WARRANTIES", "SHA256SUMS"):
        assert must in text, must


def test_verify_reports_a_changed_or_missing_file(tmp_path):
    (tmp_path / "openshoe").mkdir()
    good = lzma.decompress((REPO / "datasets" / "openshoe" / "walk_100521_44.txt.xz").read_bytes())
    (tmp_path / "openshoe" / "walk_100521_44.txt").write_bytes(good)                 # plain: fine
    (tmp_path / "openshoe" / "walk_100521_2.txt").write_bytes(good[:-1] + b"\n")     # one byte changed
    res = {c["name"]: c for c in datasets.verify(tmp_path)}
    assert res["openshoe/walk_100521_44.txt"]["ok"] and not res["openshoe/walk_100521_2.txt"]["ok"]
    assert res["openshoe/walk_100521_3.txt"]["path"] is None and not res["openshoe/walk_100521_3.txt"]["ok"]


def _clean_env(tmp_path: Path) -> dict:
    """No $PYRANAV_DATASETS, HOME elsewhere: what a user's fresh clone sees."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYRANAV_DATASETS", "PYTHONPATH")}
    env["HOME"] = str(tmp_path)
    return env


def test_found_with_no_shared_folder(tmp_path):
    """A clone with no ../shared next to it, run from another folder: the walks come from the repository, the
    nightly scenarios' ${datasets} paths resolve to them, and `pyranav datasets` says so."""
    code = ("import json; from bench import datasets; from hil.scenario import expand; "
            "root, src = datasets.location(); "
            "print(json.dumps({'root': str(root), 'source': src, "
            "'walks': [str(p) for p in datasets.openshoe_walks()], "
            "'scenario': expand('${datasets}/openshoe/walk_100521_2.txt')}))")
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=_clean_env(tmp_path), capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout)
    assert got["root"] == str(REPO / "datasets") and got["source"] == "repository datasets/"
    assert [Path(w).name for w in got["walks"]] == [f"walk_100521_{k}.txt.xz" for k in (2, 3, 30, 44)]
    assert got["scenario"] == str(REPO / "datasets" / "openshoe" / "walk_100521_2.txt.xz")
    assert "shared" not in out.stdout
    cli = subprocess.run([sys.executable, "-m", "pyranav", "datasets", "--json", "-"], cwd=tmp_path,
                         env=_clean_env(tmp_path), capture_output=True, text=True, timeout=120)
    assert cli.returncode == 0, cli.stderr
    info = json.loads(cli.stdout)
    assert info["ok"] is True and info["source"] == "repository datasets/" and len(info["files"]) == 4


def test_override_is_said_and_a_missing_override_fails(tmp_path):
    env = _clean_env(tmp_path)
    env["PYRANAV_DATASETS"] = str(tmp_path / "nowhere")
    cli = subprocess.run([sys.executable, "-m", "pyranav", "datasets"], cwd=tmp_path, env=env, capture_output=True,
                         text=True, timeout=120)
    assert cli.returncode == 2 and "Traceback" not in cli.stderr
    assert f"datasets: {tmp_path / 'nowhere'} ($PYRANAV_DATASETS): NOT A DIRECTORY" in cli.stdout
    assert "not a directory" in cli.stderr


@pytest.mark.parametrize("walk", ["walk_100521_2.txt.xz"])
def test_inspect_reads_the_compressed_walk_directly(walk, tmp_path):
    """`pyranav inspect datasets/openshoe/walk_100521_2.txt.xz` from the repository folder: no decompression step."""
    cli = subprocess.run([sys.executable, "-m", "pyranav", "inspect", f"datasets/openshoe/{walk}", "--json", "-"],
                         cwd=REPO, env=_clean_env(tmp_path), capture_output=True, text=True, timeout=120)
    assert cli.returncode == 0, cli.stderr
    info = json.loads(cli.stdout)
    assert info["format"] == "openshoe" and info["n_samples"] == 16420 and info["gaps"]["count"] == 0
    assert info["alignment"]["ok"] is True and info["import_warnings"] == []
