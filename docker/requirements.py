"""Print the requirements of pyproject.toml's project and the given extras, one a line, with the project's
references to its own extras (``wavediff[models]``) expanded. The images install these in a layer of their
own before the project's code, so that a code change rebuilds only the last, small layer.

    python3 docker/requirements.py pyproject.toml all > requirements.txt
"""

from __future__ import annotations

import re
import sys

import tomllib


def requirements(pyproject: str, extras: list[str]) -> list[str]:
    with open(pyproject, "rb") as f:
        project = tomllib.load(f)["project"]
    optional = project.get("optional-dependencies", {})
    own = re.compile(rf"{re.escape(project['name'])}\[([^\]]+)\]\s*(;.*)?", re.I)
    out, seen = list(project.get("dependencies", [])), set()

    def add(extra: str) -> None:
        if extra in seen:
            return
        seen.add(extra)
        for req in optional[extra]:
            m = own.fullmatch(req.strip())
            if m:
                for e in m.group(1).split(","):
                    add(e.strip())
            else:
                out.append(req)

    for extra in extras:
        add(extra)
    return list(dict.fromkeys(out))


if __name__ == "__main__":
    print("\n".join(requirements(sys.argv[1], sys.argv[2:])))
