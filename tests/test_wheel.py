"""The package as users get it (SPEC §13): a wheel and an sdist, each installed
into a fresh virtual environment and run from an empty directory outside the
repository.

Both are built from a copy of the working tree, so the checkout gets no
build/ directory. The wheel is installed as built; the sdist is installed
with pip, which builds its own wheel from it, as ``pip install hytaq-sitl``
does when only an sdist is found. Dependencies come through pip's usual
index and cache. A failing check prints what was installed.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tarfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = ("hytaq-sitl", "hytaq-replay", "hytaq-xbee-monitor", "hytaq-range", "hytaq-logplot", "hytaq-report")
PACKAGE_DATA = ("sitl/params/hytaq.parm", "sitl/params/hytaq_model.json", "sitl/params/custom_mode_map.json",
                "sitl/examples/demo_mission.csv")
COPY_IGNORE = shutil.ignore_patterns(".git", ".venv", "build", "dist", "*.egg-info", "__pycache__",
                                     ".pytest_cache", ".hypothesis", ".mypy_cache", ".ruff_cache", "logs")
BUILD_TIMEOUT_S = 300
RUN_TIMEOUT_S = 120


def _run(cmd: list[str | Path], cwd: Path, env: dict[str, str] | None = None, listing: str = "",
         timeout_s: float = RUN_TIMEOUT_S) -> subprocess.CompletedProcess[str]:
    """Run ``cmd``; on a non-zero exit fail with its output and ``listing``."""
    done = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout_s, stdin=subprocess.DEVNULL)
    if done.returncode != 0:
        pytest.fail(f"{' '.join(map(str, cmd))} (in {cwd}) exited {done.returncode}\n"
                    f"--- stdout\n{done.stdout}\n--- stderr\n{done.stderr}\n{listing}", pytrace=False)
    return done


@dataclass(frozen=True)
class Dists:
    wheel: Path
    sdist: Path


@dataclass(frozen=True)
class Installed:
    """A fresh venv holding one distribution and its dependencies, and an empty working directory."""

    kind: str
    venv: Path
    work: Path
    env: dict[str, str]
    listing: str

    def run(self, *args: str | Path, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
        return _run([self.venv / "bin" / str(args[0]), *args[1:]], cwd or self.work, self.env, self.listing)


@pytest.fixture(scope="module")
def dists(tmp_path_factory: pytest.TempPathFactory) -> Dists:
    """The sdist and the wheel, built like a release: ``python -m build`` in isolated build environments."""
    base = tmp_path_factory.mktemp("build")
    src = base / "src"
    shutil.copytree(ROOT, src, ignore=COPY_IGNORE)
    out = base / "dist"
    _run([sys.executable, "-m", "build", "--sdist", "--wheel", "--outdir", out, src], base,
         timeout_s=BUILD_TIMEOUT_S)
    (wheel,) = out.glob("*.whl")
    (sdist,) = out.glob("*.tar.gz")
    return Dists(wheel, sdist)


def _clean_env(venv: Path) -> dict[str, str]:
    """The environment of a user who activated ``venv``: nothing points into this checkout."""
    env = {k: v for k, v in os.environ.items() if k not in (
        "PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV", "PYTEST_ADDOPTS", "PYTEST_PLUGINS", "PYTHONDONTWRITEBYTECODE")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    env["VIRTUAL_ENV"] = str(venv)
    return env


@pytest.fixture(scope="module", params=["wheel", "sdist"])
def installed(request: pytest.FixtureRequest, dists: Dists, tmp_path_factory: pytest.TempPathFactory) -> Installed:
    """A fresh venv outside the repository with the wheel (or the sdist) and pytest installed."""
    kind: str = request.param
    base = tmp_path_factory.mktemp(f"user-{kind}")
    assert ROOT not in base.parents
    venv = base / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", venv], base)
    if kind == "wheel":
        with zipfile.ZipFile(dists.wheel) as whl:
            listing = f"--- {dists.wheel.name}\n" + "\n".join(whl.namelist())
    else:
        with tarfile.open(dists.sdist) as tar:
            listing = f"--- {dists.sdist.name}\n" + "\n".join(tar.getnames())
    artifact = dists.wheel if kind == "wheel" else dists.sdist
    # pip of this environment installs into the new one; --no-compile: the
    # byte code of what runs is written on first import (see _clean_env),
    # while compiling all of numpy, scipy and matplotlib up front would take
    # most of this test's time.
    _run([sys.executable, "-m", "pip", "--python", venv / "bin" / "python", "install", "--quiet", "--no-compile",
          artifact, "pytest"], base, listing=listing, timeout_s=BUILD_TIMEOUT_S)
    if kind == "sdist":
        (record,) = venv.glob("lib/python*/site-packages/hytaq_sitl-*.dist-info/RECORD")
        listing += "\n--- installed from it\n" + record.read_text()
    work = base / "work"
    work.mkdir()
    return Installed(kind, venv, work, _clean_env(venv), listing)


def test_wheel_holds_the_code_the_data_and_the_metadata(dists: Dists):
    with zipfile.ZipFile(dists.wheel) as whl:
        names = set(whl.namelist())
        dist_info = f"hytaq_sitl-{dists.wheel.name.split('-')[1]}.dist-info"
        metadata = whl.read(f"{dist_info}/METADATA").decode()
        entry_points = whl.read(f"{dist_info}/entry_points.txt").decode()
    listing = "\n".join(sorted(names))
    sources = [p.relative_to(ROOT).as_posix() for pkg in ("hytaq_fw", "sitl") for p in (ROOT / pkg).rglob("*.py")]
    data = [f"sitl/{p.parent.name}/{p.name}" for d in ("params", "examples") for p in (ROOT / d).iterdir()
            if p.is_file()]
    missing = sorted(set(sources + data + list(PACKAGE_DATA)) - names)
    assert not missing, f"missing from the wheel: {missing}\n{listing}"
    assert not {n.split("/")[0] for n in names} - {"hytaq_fw", "sitl", dist_info}, listing
    assert f"{dist_info}/licenses/LICENSE" in names, listing
    assert "License-Expression: GPL-3.0-or-later" in metadata
    assert "Requires-Python: >=3.11" in metadata
    assert "Classifier: Framework :: Pytest" in metadata
    assert "Provides-Extra: test" in metadata
    assert "Project-URL" not in metadata
    for script in SCRIPTS:
        assert f"{script} = " in entry_points, entry_points
    assert "hytaq_sitl = sitl.pytest_plugin" in entry_points


def test_sdist_holds_the_sources_to_build_and_test_from(dists: Dists):
    with tarfile.open(dists.sdist) as tar:
        top = tar.getnames()[0].split("/")[0]
        names = {n.removeprefix(f"{top}/") for n in tar.getnames()}
    for name in ("pyproject.toml", "setup.py", "LICENSE", "CHANGELOG.md", "README.md", "params/hytaq.parm",
                 "params/hytaq_model.json", "params/custom_mode_map.json", "examples/demo_mission.csv",
                 "tools/rc_replay.py", "tests/test_downstream_example.py", "docs/SPEC.md"):
        assert name in names, "\n".join(sorted(names))
    assert not [n for n in names if n.endswith(".pyc") or n.startswith(".venv")]


def test_installed_code_runs_from_the_venv_not_the_checkout(installed: Installed):
    done = installed.run("python", "-c", "import sitl.main, sitl.plant.model as m; "
                         "print(sitl.main.__file__); print(sitl.main.DEFAULT_PARAMS); print(m.DEFAULT_MODEL_PATH)")
    for line in done.stdout.split():
        path = Path(line)
        assert installed.venv in path.parents and path.is_file(), done.stdout


def test_emulator_starts_and_exits_at_the_duration(installed: Installed):
    done = installed.run("hytaq-sitl", "--speedup", "0", "--duration", "3", "--no-out", "--xbee", "none",
                         "--tcp", "127.0.0.1:0")
    assert done.stdout.startswith("READY tcp=127.0.0.1:"), done.stdout
    assert list((installed.work / "logs").glob("*.BIN"))  # the state went into the working directory


def test_emulator_takes_a_user_defaults_file(installed: Installed):
    (installed.work / "mine.parm").write_text("SYSID_THISMAV 7\n")
    done = installed.run("hytaq-sitl", "--speedup", "0", "--duration", "1", "--no-out", "--xbee", "none",
                         "--tcp", "127.0.0.1:0", "--defaults", "mine.parm", "--surface", "turf",
                         "--state-dir", installed.work / "mine")
    assert "SYSID 7" in done.stderr, done.stderr


def test_every_console_script_runs(installed: Installed):
    """``--help`` of each, all at once (each imports its part of the package and its dependencies)."""
    procs = {script: subprocess.Popen([installed.venv / "bin" / script, "--help"], cwd=installed.work,
                                      env=installed.env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                      stderr=subprocess.PIPE, text=True)
             for script in SCRIPTS}
    failed = []
    for script, proc in procs.items():
        out, err = proc.communicate(timeout=RUN_TIMEOUT_S)
        if proc.returncode != 0 or not out.startswith(f"usage: {script}"):
            failed.append(f"{script} --help exited {proc.returncode}\n--- stdout\n{out}\n--- stderr\n{err}")
    assert not failed, "\n".join(failed) + "\n" + installed.listing


def test_range_analysis_json(installed: Installed):
    result = json.loads(installed.run("hytaq-range", "--json").stdout)
    assert [row["name"] for row in result["rows"]] == ["flight", "linoleum", "carpet", "turf"]
    assert set(result["crossover_mps"]) == {"linoleum", "carpet", "turf"}


def test_readme_downstream_example_with_the_installed_plugin(installed: Installed):
    project = installed.work / "downstream"
    project.mkdir()
    shutil.copy(ROOT / "tests" / "test_downstream_example.py", project)
    done = installed.run("python", "-m", "pytest", "-q", "-p", "no:cacheprovider", cwd=project)
    assert "1 passed" in done.stdout, done.stdout
