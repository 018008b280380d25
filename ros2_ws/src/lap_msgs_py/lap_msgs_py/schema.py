"""Message classes by interface name and their full ``ros2msg`` definitions for MCAP.

An MCAP schema of encoding ``ros2msg`` is the message's .msg text followed by the text of
every type it uses, each after a line of 80 ``=`` and ``MSG: pkg/Type`` (what rosbag2 writes
and what mcap_ros2, rosbags and Foxglove read). The texts come from the installed interface
packages (``share/<pkg>/msg/<Type>.msg``, found through the ament index).
"""

from __future__ import annotations

import importlib
import re
from functools import cache
from pathlib import Path

PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16",
              "uint16", "int32", "uint32", "int64", "uint64", "string", "wstring"}
SEPARATOR = "=" * 80


def message_class(type_name: str):
    """The Python class of ``pkg/msg/Type``."""
    pkg, kind, name = _split(type_name)
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def _split(type_name: str) -> tuple[str, str, str]:
    parts = type_name.split("/")
    if len(parts) == 2:
        return parts[0], "msg", parts[1]
    if len(parts) == 3:
        return parts[0], parts[1], parts[2]
    raise ValueError(f"not an interface name: {type_name!r}")


@cache
def _msg_text(pkg: str, name: str) -> str:
    from ament_index_python.packages import get_package_share_directory
    path = Path(get_package_share_directory(pkg)) / "msg" / f"{name}.msg"
    return path.read_text()


def _dependencies(pkg: str, text: str) -> list[tuple[str, str]]:
    deps = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        ftype, rest = (line.split(None, 1) + [""])[:2]
        if "=" in rest.split()[0] if rest else False:      # a constant: "int8 NAME=1"
            continue
        base = re.sub(r"\[.*\]$", "", ftype)
        base = re.sub(r"<=\d+$", "", base)
        if base in PRIMITIVES:
            continue
        dep_pkg, dep_name = base.split("/") if "/" in base else (pkg, base)
        if dep_pkg == "" or dep_name == "":
            continue
        deps.append((dep_pkg, dep_name))
    return deps


@cache
def definition(type_name: str) -> str:
    """The full ros2msg definition of ``pkg/msg/Type`` (the MCAP schema data)."""
    pkg, _, name = _split(type_name)
    parts = [_msg_text(pkg, name).rstrip("\n")]
    seen = {(pkg, name)}
    queue = _dependencies(pkg, parts[0])
    while queue:
        dep = queue.pop(0)
        if dep in seen:
            continue
        seen.add(dep)
        text = _msg_text(*dep).rstrip("\n")
        parts.append(f"{SEPARATOR}\nMSG: {dep[0]}/{dep[1]}\n{text}")
        queue += _dependencies(dep[0], text)
    return "\n".join(parts) + "\n"
