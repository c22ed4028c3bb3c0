"""Check, offline, that every dependency key of the given package.xml files resolves with rosdep.

A key resolves when it is a package of the workspace itself (``rosdep install --ignore-src``), a
ROS package released in the distribution file, or a system key of the rosdep data (``base.yaml``,
``python.yaml``) with a definition for every release platform of the distribution (Jazzy: Ubuntu
noble, Debian bookworm). Usage::

    python .ci/check_rosdep.py ROSDEP_DIR DISTRO package.xml [package.xml ...]

Exit 0 when every key resolves, 1 with one line per unresolved key otherwise, 2 on bad usage.
"""

from __future__ import annotations

import sys
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import yaml

USAGE = "usage: python .ci/check_rosdep.py ROSDEP_DIR DISTRO package.xml [package.xml ...]"
DEPEND_TAGS = ("depend", "build_depend", "build_export_depend", "buildtool_depend",
               "buildtool_export_depend", "exec_depend", "test_depend", "doc_depend")


def package_keys(path: Path) -> tuple[str, set[str]]:
    """The package's name and every dependency key it declares."""
    root = ET.parse(path).getroot()
    keys = {e.text.strip() for tag in DEPEND_TAGS for e in root.iter(tag) if e.text}
    return root.findtext("name", "").strip(), keys


def released_packages(distribution: dict[str, Any]) -> set[str]:
    """Every ROS package the distribution file releases (a repository's name or its packages)."""
    names: set[str] = set()
    for repo, entry in (distribution.get("repositories") or {}).items():
        release = (entry or {}).get("release")
        if release:
            names.update(release.get("packages") or [repo])
    return names


def resolves_on(definition: Any, os_name: str, codename: str) -> bool:
    """True when a rosdep definition has an installer rule for ``os_name`` / ``codename``."""
    if not isinstance(definition, dict) or os_name not in definition:
        return False
    rule = definition[os_name]
    if isinstance(rule, dict) and not ({"pip", "apt", "source"} & set(rule)):
        rule = rule.get(codename, rule.get("*"))
    return rule is not None


def main(argv: list[str]) -> int:
    """Report the keys of the given package.xml files that rosdep cannot resolve."""
    if len(argv) < 3:
        print(USAGE, file=sys.stderr)
        return 2
    rosdep_dir, distro, xmls = Path(argv[0]), argv[1], [Path(a) for a in argv[2:]]
    distribution = yaml.safe_load((rosdep_dir / f"{distro}-distribution.yaml").read_text())
    system: dict[str, Any] = {}
    for name in ("base.yaml", "python.yaml"):
        system.update(yaml.safe_load((rosdep_dir / name).read_text()))
    platforms = [(os_name, codename) for os_name, codenames in distribution["release_platforms"].items()
                 if os_name in ("ubuntu", "debian") for codename in codenames]
    ros = released_packages(distribution)
    packages = dict(package_keys(p) for p in xmls)
    bad = []
    for path, (name, keys) in zip(xmls, (package_keys(p) for p in xmls), strict=True):
        for key in sorted(keys):
            if key in packages or key in ros:
                continue
            missing = [f"{o} {c}" for o, c in platforms if not resolves_on(system.get(key), o, c)]
            if key not in system:
                bad.append(f"{path}: {name}: cannot locate rosdep definition for [{key}]")
            elif missing:
                bad.append(f"{path}: {name}: [{key}] has no rule for {', '.join(missing)}")
    for line in bad:
        print(line)
    total = sum(len(k) for k in packages.values())
    print(f"rosdep ({distro}): {total - len(bad)} of {total} keys of {', '.join(packages)} resolve")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
