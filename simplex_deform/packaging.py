"""`package`: one extension zip per platform, each bundling unmodified scipy (and cholespy)
wheels for Python 3.11 (Blender 4.2–5.0) and 3.13 (5.1+), never numpy (DESIGN.md §2).

The wheels are fetched with pip into `wheels/` (not committed); the zips are built by Blender's
own extension tool (`blender_ext.py build --split-platforms`) from a staged copy of the tree whose
manifest lists the wheels.
"""

import os
import pathlib
import shutil
import subprocess
import sys
import tempfile

from .core.errors import SimplexDeformError

ROOT = pathlib.Path(__file__).resolve().parent.parent
BUNDLED = ("scipy==1.17.1", "cholespy==2.2.0")
PYTHONS = ("3.11", "3.13")
PLATFORMS = {  # Blender platform -> pip platform tags
    "linux-x64": ("manylinux_2_28_x86_64", "manylinux_2_27_x86_64", "manylinux_2_17_x86_64",
                  "manylinux2014_x86_64"),
    "windows-x64": ("win_amd64",),
    "macos-arm64": ("macosx_12_0_arm64", "macosx_11_0_arm64"),
    "macos-x64": ("macosx_10_14_x86_64", "macosx_10_9_x86_64"),
}
STAGED = ("blender_manifest.toml", "__init__.py", "README.md", "simplex_deform")


class PackageError(SimplexDeformError):
    """Packaging failed: a wheel could not be fetched or Blender's tool rejected the build."""


def blender_ext_tool():
    """Path of blender_ext.py inside this Blender (the bpy module or an installed Blender)."""
    import bpy

    scripts = bpy.utils.system_resource("SCRIPTS")
    path = pathlib.Path(scripts) / "addons_core" / "bl_pkg" / "cli" / "blender_ext.py"
    if not path.exists():
        raise PackageError(f"Blender's extension tool is not at {path}")
    return path


def fetch_wheels(platforms, wheel_dir, say=print):
    """pip download the bundled wheels for each platform and Python; returns their paths."""
    wheel_dir = pathlib.Path(wheel_dir)
    wheel_dir.mkdir(parents=True, exist_ok=True)
    found = []
    for platform in platforms:
        for python in PYTHONS:
            tag = python.replace(".", "")
            cmd = [sys.executable, "-m", "pip", "download", "--quiet", "--only-binary=:all:",
                   "--no-deps", "--python-version", python, "--implementation", "cp",
                   "--abi", f"cp{tag}", "--abi", "abi3", "--dest", str(wheel_dir)]
            for p in PLATFORMS[platform]:
                cmd += ["--platform", p]
            say(f"package: fetching {', '.join(BUNDLED)} for {platform}, Python {python}")
            done = subprocess.run(cmd + list(BUNDLED), capture_output=True, text=True)
            if done.returncode != 0:
                raise PackageError(f"pip could not fetch wheels for {platform} / Python "
                                   f"{python}: {done.stderr.strip().splitlines()[-1]}")
            for requirement in BUNDLED:
                match = _wheels_for(wheel_dir, requirement, tag, PLATFORMS[platform])
                if not match:
                    raise PackageError(f"no {requirement} wheel for {platform} / "
                                       f"Python {python}")
                found.append(match[0])
    return sorted(set(found))


def _wheels_for(wheel_dir, requirement, tag, platform_tags):
    """Cached wheels of exactly the pinned version (name==version) for one Python and platform."""
    name, version = requirement.split("==")
    out = []
    for w in sorted(pathlib.Path(wheel_dir).glob(f"{name}-{version}-*.whl")):
        parts = w.stem.split("-")
        python_tag, plat = parts[-3], parts[-1]
        python_ok = python_tag == f"cp{tag}" or (parts[-2] == "abi3" and
                                                 int(python_tag[2:]) <= int(tag))
        if python_ok and any(p in plat.split(".") for p in platform_tags):
            out.append(w)
    return out


def stage(wheels, platforms, staging):
    """Copy the extension's files and write a manifest that lists the wheels and platforms."""
    staging = pathlib.Path(staging)
    for name in STAGED:
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, staging / name,
                            ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(src, staging / name)
    (staging / "wheels").mkdir()
    for w in wheels:
        shutil.copy2(w, staging / "wheels" / w.name)
    manifest = (staging / "blender_manifest.toml").read_text()
    listed = ",\n".join(f'  "./wheels/{w.name}"' for w in wheels)
    manifest = manifest.replace(
        "\n[build]",
        f"\nplatforms = {list(platforms)!r}\nwheels = [\n{listed},\n]\n\n[build]".replace("'", '"'),
        1,
    )
    (staging / "blender_manifest.toml").write_text(manifest)


def build(out_dir, platforms=tuple(PLATFORMS), wheel_dir=None, say=print):
    """Fetch wheels, stage, build one zip per platform and validate each. Returns the zips."""
    platforms = [p.replace("_", "-") for p in platforms]  # also the zips' spelling, linux_x64
    unknown = [p for p in platforms if p not in PLATFORMS]
    if unknown:
        raise PackageError(f"unknown platform {unknown[0]!r}; choose from {list(PLATFORMS)}")
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    wheels = fetch_wheels(platforms, wheel_dir or ROOT / "wheels", say)
    tool = blender_ext_tool()
    with tempfile.TemporaryDirectory(prefix="simplex_stage_") as staging:
        stage(wheels, platforms, staging)
        say("package: building with Blender's extension tool")
        done = subprocess.run([sys.executable, str(tool), "build", "--source-dir", staging,
                               "--output-dir", str(out_dir), "--split-platforms"],
                              capture_output=True, text=True)
        if done.returncode != 0:
            raise PackageError(f"the extension build failed: {done.stdout}{done.stderr}")
    zips = sorted(out_dir.glob("simplex_deform-*.zip"))
    zips = [z for z in zips if any(z.stem.endswith(p.replace("-", "_")) for p in platforms)]
    for z in zips:
        done = subprocess.run([sys.executable, str(tool), "validate", str(z)],
                              capture_output=True, text=True)
        if done.returncode != 0:
            raise PackageError(f"{z.name} does not validate: {done.stdout}{done.stderr}")
        say(f"package: {z} ({os.path.getsize(z) / 2**20:.1f} MB)")
    if len(zips) != len(platforms):
        raise PackageError(f"expected {len(platforms)} zips in {out_dir}, found {len(zips)}")
    return zips
