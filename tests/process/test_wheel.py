"""The wheel installs one top-level package, ``lookout``, and every module in it imports from the
installed copy (not from this checkout), in a clean virtual environment.

The venv sees the machine's site-packages for the heavy dependencies (torch, pybullet, ...) but
gets Lookout itself only from the wheel; the imports run outside the repository so no folder of
the checkout can stand in for a missing package.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

IMPORT_ALL = r"""
import importlib, pkgutil, sys
import lookout
bad = [p for p in lookout.__path__ if not p.startswith(sys.prefix)]
assert not bad, f"lookout imported from outside the venv: {bad}"
names = sorted(m.name for m in pkgutil.walk_packages(lookout.__path__, "lookout."))
for name in names:
    mod = importlib.import_module(name)
    assert mod.__file__.startswith(sys.prefix), (name, mod.__file__)
print(len(names), "modules")
print("\n".join(names))
"""


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    # build from a copy: setuptools writes build/ and *.egg-info beside the sources
    src = out / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(".git", "build", "runs", "*.egg-info", "__pycache__"))
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(out), str(src)],
        check=True,
        timeout=300,
        cwd=out,
    )
    (whl,) = out.glob("lookout-*.whl")
    return whl


def test_wheel_has_one_top_level_package(wheel: Path) -> None:
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/", 1)[0] for n in names}
    assert top == {"lookout", f"{wheel.name.split('-')[0]}-{wheel.name.split('-')[1]}.dist-info"}, top
    for runtime in ("actors", "learner", "envs", "bridge", "deploy", "experiments"):
        assert f"lookout/{runtime}/__init__.py" in names
    assert "lookout/bridge/odrive_cansimple.dbc" in names  # the bridge's frame database ships


@pytest.mark.slow
def test_every_module_imports_from_the_installed_wheel(wheel: Path, tmp_path: Path) -> None:
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(system_site_packages=True, with_pip=False).create(env_dir)
    py = env_dir / "bin" / "python"
    subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "-q", str(wheel)],
        check=True,
        timeout=300,
        cwd=tmp_path,
    )
    res = subprocess.run([str(py), "-c", IMPORT_ALL], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-4000:]
    listed = set(res.stdout.split())
    for module in (
        "lookout.actors.loop",
        "lookout.learner.loop",
        "lookout.envs.registry",
        "lookout.bridge.core",
        "lookout.deploy.pilot",
        "lookout.experiments.bench_throughput",
        "lookout.cli",
    ):
        assert module in listed
    # the console script of the wheel runs from the venv
    res = subprocess.run(
        [str(env_dir / "bin" / "lookout"), "bench", "--help"], cwd=tmp_path, capture_output=True, text=True, timeout=120
    )
    assert res.returncode == 0 and "throughput" in res.stdout, res.stdout + res.stderr
