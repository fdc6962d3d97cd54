"""The install: environment.txt (everything, pinned) and pyproject.toml's core and extras hold
the same pins, and every optional package a module imports belongs to an extra."""

import re

import tomllib
from conftest import REPO_ROOT

from c2f.errors import EXTRAS


def pins(lines) -> dict[str, str]:
    found = {}
    for line in lines:
        line = line.split("#")[0].strip()
        if line and not line.startswith("-"):
            name, version = re.fullmatch(r"([A-Za-z0-9_.\-]+)==([\w.]+)", line).groups()
            found[name.lower()] = version
    return found


def test_environment_txt_pins_exactly_the_core_and_every_extra():
    project = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())["project"]
    declared = pins(project["dependencies"])
    for extra in project["optional-dependencies"].values():
        extra_pins = pins(extra)
        assert not set(extra_pins) & set(declared), "a package in two places"
        declared.update(extra_pins)
    assert pins((REPO_ROOT / "environment.txt").read_text().splitlines()) == declared
    assert set(project["optional-dependencies"]) == {"notebooks", "sfm", "deploy", "course", "dev"}


def test_every_optional_import_names_the_extra_that_installs_it():
    extras = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    for package, extra in EXTRAS.items():
        assert package in pins(extras[extra]), (package, extra)
    core = pins(tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())["project"]["dependencies"])
    assert not set(EXTRAS) & set(core)  # an optional package is not in the core


def test_ci_runs_the_readme_test_command_with_only_the_strict_switches_added():
    readme = (REPO_ROOT / "README.md").read_text()
    tests_section = readme[readme.index("\n## Tests\n") :]
    command = re.search(r"```bash\n(.+?)\n```", tests_section, re.S).group(1).strip()
    ci_lines = [line for line in (REPO_ROOT / ".ci" / "run").read_text().splitlines() if "pytest" in line]
    assert len(ci_lines) == 1, ci_lines
    switches = ci_lines[0].split()
    strict = [word for word in switches if word.startswith("C2F_REQUIRE_")]
    assert sorted(strict) == ["C2F_REQUIRE_EXTRAS=1", "C2F_REQUIRE_SHARED=1"]
    assert " ".join(word for word in switches if word not in strict) == command
