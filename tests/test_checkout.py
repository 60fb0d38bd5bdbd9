"""The repository works from a clone in a folder named like the project, `simplex-deform`
(no Python identifier): pytest, collecting from the repository root, must not fail on the root
`__init__.py` (the extension's entry point), issue 15 item 1."""

import pathlib
import shutil
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_tests_run_from_a_clone_in_a_hyphenated_folder(tmp_path):
    clone = tmp_path / "simplex-deform"
    clone.mkdir()
    for name in ("__init__.py", "pyproject.toml", "blender_manifest.toml"):
        shutil.copy(ROOT / name, clone / name)
    ignore = shutil.ignore_patterns("__pycache__", "results", "data")
    shutil.copytree(ROOT / "simplex_deform", clone / "simplex_deform", ignore=ignore)
    (clone / "tests" / "core").mkdir(parents=True)
    for name in ("conftest.py", "helpers.py", "core/test_errors.py"):
        shutil.copy(ROOT / "tests" / name, clone / "tests" / name)
    run = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider"],
                         cwd=clone, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-2000:]
    assert " passed" in run.stdout
