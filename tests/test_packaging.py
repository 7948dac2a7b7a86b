"""The distribution installs one top-level package, ``antnav``, covering every source folder."""

from __future__ import annotations

import subprocess
import sys
import sysconfig
import tomllib
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def source_packages() -> set[str]:
    """Every folder of the repository with an __init__.py, as the dotted name it installs under."""
    found = {"antnav"}
    for init in ROOT.rglob("__init__.py"):
        folder = init.parent.relative_to(ROOT)
        if folder.parts and folder.parts[0] not in ("tests", "build", ".git") and folder != Path("."):
            found.add(".".join(("antnav", *folder.parts)))
    return found


def test_every_source_folder_is_a_declared_package() -> None:
    declared = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    assert declared == source_packages()


def test_the_installed_distribution_has_one_top_level_name() -> None:
    # Look in site-packages itself: from the repository root a build's antnav.egg-info would answer first.
    (dist,) = metadata.distributions(name="antnav", path=[sysconfig.get_paths()["purelib"]])
    tops = {Path(f).parts[0] for f in dist.files or [] if Path(f).parts[0] not in ("..",)}
    tops = {t for t in tops if not t.endswith((".dist-info", ".pth")) and t != "__pycache__"}
    # a regular install holds the package itself; an editable one only its import finder
    assert tops == {"antnav"} or all(t.startswith("__editable__") for t in tops), tops


def test_python_dash_m_antnav_is_the_cli() -> None:
    proc = subprocess.run([sys.executable, "-m", "antnav", "--help"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "Usage: antnav" in proc.stdout


def test_the_old_top_level_names_are_not_importable() -> None:
    names = ("driver", "hil", "localization", "firmware_mock", "cli", "evaluation")
    code = f"import importlib.util as u; print([n for n in {names!r} if u.find_spec(n)])"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd="/")
    assert proc.stdout.strip() == "[]", proc.stdout
