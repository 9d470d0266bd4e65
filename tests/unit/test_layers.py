"""Every module of the installed package sits in one of the import-linter layers, so no new
module escapes the layer contract that .ci/lint-imports checks (an unlisted module is unchecked)."""

from __future__ import annotations

import configparser
import re
from pathlib import Path

import lookout

ROOT = Path(__file__).resolve().parents[2]


def _layered() -> set[str]:
    cp = configparser.ConfigParser()
    cp.read(ROOT / ".importlinter")
    layers = cp["importlinter:contract:layers"]["layers"]
    return set(re.findall(r"lookout(?:\.[a-z_]+)+", layers))


def test_every_top_level_module_and_package_is_in_a_layer():
    layered = _layered()
    here = Path(lookout.__file__).parent
    mine = {f"lookout.{p.stem}" for p in here.glob("*.py") if p.stem != "__init__"}
    mine |= {f"lookout.{p.parent.name}" for p in here.glob("*/__init__.py")}
    mine |= {f"lookout.{name}" for name in ("actors", "learner", "envs", "bridge", "deploy")}
    assert mine - layered == set(), f"add to a layer in .importlinter: {sorted(mine - layered)}"
    assert layered - mine == set(), f"no such module: {sorted(layered - mine)}"
