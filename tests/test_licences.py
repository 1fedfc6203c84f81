"""Licences: blindhex is Apache-2.0, and every pinned dependency's licence, as its installed
metadata states it, is in docs/licences.md and is one that allows that."""

from __future__ import annotations

import importlib.metadata as md
import re
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# Licences (or one alternative of an "OR") that let an Apache-2.0 project depend on the
# package: permissive ones, and the MPL 2.0 (copyleft per file, only the package's own).
ALLOWED = {
    "MIT", "MIT License", "MIT-0", "MIT-CMU", "BSD", "BSD License", "BSD-2-Clause", "BSD-3-Clause", "0BSD",
    "Apache-2.0", "Apache 2.0", "Apache Software License", "PSF-2.0", "Python Software Foundation License",
    "Zlib", "CC0-1.0", "MPL-2.0", "Mozilla Public License 2.0 (MPL 2.0)", "DFSG approved",
}


def licence(name: str) -> str:
    """A distribution's licence as its metadata states it: License-Expression, else its
    licence classifiers, else the first line of its License field."""
    m = md.metadata(name)
    if m.get("License-Expression"):
        return m["License-Expression"]
    classifiers = [c.split("::")[-1].strip() for c in m.get_all("Classifier") or [] if c.startswith("License ::")]
    if classifiers:
        return " OR ".join(classifiers)
    return (m.get("License") or "").strip().splitlines()[0]


def pins() -> dict[str, str]:
    lines = (ROOT / "requirements.lock").read_text().splitlines()
    return dict(line.split("==") for line in lines if line.strip() and not line.startswith("#"))


def documented() -> dict[str, tuple[str, str]]:
    rows = re.findall(r"^\| (\S+) \| (\S+) \| (.+?) \|$", (ROOT / "docs" / "licences.md").read_text(), re.M)
    return {name: (version, lic) for name, version, lic in rows if name not in ("package", "---")}


def allowed(lic: str) -> bool:
    """An OR is allowed if one side is; an AND if every part is."""
    return any(all(part.strip() in ALLOWED for part in alt.split(" AND ")) for alt in lic.split(" OR "))


def test_blindhex_is_apache_2():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert project["license"] == "Apache-2.0" and project["license-files"] == ["LICENSE"]
    text = (ROOT / "LICENSE").read_text()
    assert "Apache License" in text and "Version 2.0, January 2004" in text


def test_every_pin_is_installed_documented_and_allowed():
    docs = documented()
    for name, version in pins().items():
        assert md.version(name) == version, f"{name}: {md.version(name)} installed, {version} pinned"
        assert name in docs, f"{name} is pinned but not in docs/licences.md"
        lic = licence(name)
        assert docs[name] == (version, lic), f"{name}: docs/licences.md says {docs[name]}, installed {(version, lic)}"
        assert allowed(lic), f"{name}: licence {lic!r} is not one an Apache-2.0 project may depend on (ALLOWED)"
    assert set(docs) == set(pins()), f"in docs/licences.md but not pinned: {sorted(set(docs) - set(pins()))}"


def test_the_allow_list_refuses_a_copyleft_licence():
    assert allowed("MIT OR Apache-2.0") and allowed("BSD-3-Clause AND 0BSD AND MIT")
    assert not allowed("GPL-3.0-only") and not allowed("MIT AND GPL-2.0-or-later")
