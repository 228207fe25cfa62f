"""The Python locks (requirements/*.txt, written by scripts/lock.sh) cover what the pyprojects ask
for: every direct dependency of each install set is pinned, at a version its specifier allows,
with hashes. A dependency added to a pyproject without refreshing the locks fails here."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.version import Version

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[3]
PACKAGES = {
    "uav-env": ROOT / "clients/python/pyproject.toml",
    "uav-env-train": ROOT / "clients/python-train/pyproject.toml",
}
PYTHONS = ["3.11", "3.12", "3.13"]


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _install_set(name: str) -> list[tuple[str, set[str]]]:
    """(package, extras) lines of requirements/<name>.in."""
    out = []
    for line in (ROOT / "requirements" / f"{name}.in").read_text().splitlines():
        m = re.fullmatch(r"-e \./clients/(python(?:-train)?)(?:\[([^\]]*)\])?", line.strip())
        if m:
            package = "uav-env" if m.group(1) == "python" else "uav-env-train"
            out.append((package, {e.strip() for e in (m.group(2) or "").split(",") if e}))
    return out


def _direct_requirements(name: str, python: str) -> list[Requirement]:
    """Every third-party requirement the set pulls in directly, following uav-env[...] links."""
    env = {"python_version": python, "sys_platform": "linux", "platform_machine": "x86_64"}
    todo, seen, out = list(_install_set(name)), set(), []
    while todo:
        package, extras = todo.pop()
        for extra in {""} | extras:
            if (package, extra) in seen:
                continue
            seen.add((package, extra))
            project = tomllib.loads(PACKAGES[package].read_text())["project"]
            deps = project["optional-dependencies"][extra] if extra else project["dependencies"]
            for text in deps:
                req = Requirement(text)
                if req.marker is not None and not req.marker.evaluate(env):
                    continue
                if _norm(req.name) in PACKAGES:
                    todo.append((_norm(req.name), set(req.extras)))
                else:
                    out.append(req)
    return out


def _pins(lock: Path) -> dict[str, tuple[Version, int]]:
    """{name: (version, number of hashes)} of a lock."""
    pins: dict[str, tuple[Version, int]] = {}
    current = None
    for line in lock.read_text().splitlines():
        m = re.match(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s;\\]+)", line)
        if m:
            current = _norm(m.group(1))
            pins[current] = (Version(m.group(2)), 0)
        elif current and "--hash=sha256:" in line:
            version, hashes = pins[current]
            pins[current] = (version, hashes + 1)
    return pins


@pytest.mark.parametrize("python", PYTHONS)
@pytest.mark.parametrize("name", ["full", "main", "trainer"])
def test_every_direct_dependency_is_pinned_with_hashes(name: str, python: str) -> None:
    lock = ROOT / "requirements" / f"{name}-py{python}.txt"
    pins = _pins(lock)
    assert pins, f"{lock} pins nothing"
    for package, (_, hashes) in pins.items():
        assert hashes > 0, f"{lock}: {package} has no hash"
    requirements = _direct_requirements(name, python)
    assert requirements
    for req in requirements:
        key = _norm(req.name)
        assert key in pins, f"{lock} lacks {req} (run scripts/lock.sh)"
        assert req.specifier.contains(pins[key][0], prereleases=True), (
            f"{lock} pins {req.name}=={pins[key][0]}, outside {req} (run scripts/lock.sh)"
        )
    # The local packages are installed editable on top, never from an index.
    assert not set(PACKAGES) & set(pins)


def test_the_main_set_is_inside_the_full_one() -> None:
    for python in PYTHONS:
        full = _pins(ROOT / "requirements" / f"full-py{python}.txt")
        main = _pins(ROOT / "requirements" / f"main-py{python}.txt")
        assert set(main) <= set(full)
