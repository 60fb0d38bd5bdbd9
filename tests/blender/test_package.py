"""The real install path: `package` builds a zip with Blender's own tool, it validates, installs
into an empty user folder, enables and binds with the scipy it bundles."""

import json
import os
import pathlib
import subprocess
import sys
import zipfile

from blender_helpers import DATA

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parents[1]


def test_packaged_extension_installs_and_binds_with_its_bundled_scipy(tmp_path):
    out = tmp_path / "dist"
    built = subprocess.run(
        [sys.executable, "-m", "simplex_deform", "package", "--out", str(out),
         "--platform", "linux-x64"],
        cwd=ROOT, capture_output=True, text=True, timeout=900,
    )
    assert built.returncode == 0, built.stderr
    (zip_path,) = out.glob("simplex_deform-*-linux_x64.zip")
    names = zipfile.ZipFile(zip_path).namelist()
    assert "blender_manifest.toml" in names and "simplex_deform/core/deformer.py" in names
    wheels = [n for n in names if n.endswith(".whl")]
    assert any(n.startswith("wheels/scipy-1.17.1-cp311") for n in wheels)
    assert any(n.startswith("wheels/scipy-1.17.1-cp313") for n in wheels)
    assert not any("numpy" in n for n in wheels) and not any(n.startswith("tests/") for n in names)

    user = tmp_path / "user"
    user.mkdir()
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(user))
    run = subprocess.run([sys.executable, str(HERE / "install_check.py"), str(zip_path),
                          str(DATA / "CesiumMan.glb")],
                         cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    line = next(x for x in run.stdout.splitlines() if x.startswith("RESULT "))
    result = json.loads(line[len("RESULT "):])
    assert result["install"] == ["FINISHED"] and result["enabled"]
    assert result["scipy"].startswith(str(user))
    assert result["bind"] == ["FINISHED"]
    assert result["moved"] > 0.05
