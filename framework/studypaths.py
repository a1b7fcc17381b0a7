"""Field paths in a raw study mapping, as ``--set``, ``variants`` and a search space write them (``a.b[0].c``, with
``*`` for every key of a mapping): their parts, setting a value at one (a bare component name gains params),
removing the null one wrote, and whether a path runs through a removed field.
"""

from __future__ import annotations

import re
from typing import Any

from .errors import StudyError


_SEGMENT = re.compile(r"([^.\[\]]+)|\[(\d+)\]")


def _segments(dotted: str) -> list[str | int]:
    out: list[str | int] = []
    for name, index in _SEGMENT.findall(dotted):
        out.append(int(index) if index else (int(name) if name.isdigit() else name))
    return out


def _drop_path(node: Any, path: list[str | int]) -> None:
    """Remove the null ``set_path`` wrote at ``path`` (a ``*`` before the last part reaches every key, as there)."""
    seg, rest = path[0], path[1:]
    if not rest:
        if isinstance(node, dict) and seg in node and node[seg] is None:
            node.pop(seg)
        return
    if seg == "*" and isinstance(node, dict):
        children = list(node.values())
    elif isinstance(node, dict) and seg in node:
        children = [node[seg]]
    elif isinstance(node, list) and isinstance(seg, int) and seg < len(node):
        children = [node[seg]]
    else:
        children = []
    for child in children:
        if isinstance(child, (dict, list)):
            _drop_path(child, rest)


def set_path(raw: dict[str, Any], dotted: str, value: Any) -> None:
    """Set the field at ``dotted`` (``a.b[0].c``) in a study mapping; a bare component name gains params."""
    path = _segments(dotted)
    if not path:
        raise StudyError(None, dotted, "an override needs a field path before '='")
    node: Any = raw
    for i, seg in enumerate(path[:-1]):
        if seg == "*":  # every key of this mapping, e.g. streams.vision.encoders[0].*.weights=none
            if not isinstance(node, dict):
                raise StudyError(
                    None, dotted, f"'*' stands for every key of a mapping, but here is a {type(node).__name__}"
                )
            rest = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in path[i + 1 :]).lstrip(".")
            for key in list(node):
                if node[key] is None:
                    node[key] = {}
                set_path(node[key], rest, value)
            return
        nxt = path[i + 1]
        if isinstance(node, list):
            if not isinstance(seg, int) or seg >= len(node):
                raise StudyError(None, dotted, f"no list item {seg} here (the list has {len(node)})")
            if isinstance(node[seg], str) and node[seg] == nxt:  # a bare component name gets params
                node[seg] = {node[seg]: {}}
            node = node[seg]
            continue
        if not isinstance(node, dict):
            raise StudyError(None, dotted, f"'{'.'.join(map(str, path[:i]))}' is a value, not a mapping")
        if isinstance(node.get(seg), str) and node[seg] == nxt:
            node[seg] = {node[seg]: {}}
        elif isinstance(node.get(seg), dict) and len(node[seg]) == 1 and nxt in node[seg] and node[seg][nxt] is None:
            node[seg][nxt] = {}
        node = node.setdefault(seg, {} if not isinstance(nxt, int) else [])
    last = path[-1]
    if isinstance(node, list):
        if not isinstance(last, int) or last >= len(node):
            raise StudyError(None, dotted, f"no list item {last} here (the list has {len(node)})")
        node[last] = value
    elif isinstance(node, dict):
        node[last] = value
    else:
        raise StudyError(None, dotted, "the path goes through a value, not a mapping")


def _removed(raw: dict[str, Any], dotted: str) -> bool:
    """Whether the path runs through a field set to null (removed)."""
    node: Any = raw
    for seg in _segments(dotted)[:-1]:
        if isinstance(node, dict) and seg in node:
            node = node[seg]
        elif isinstance(node, list) and isinstance(seg, int) and seg < len(node):
            node = node[seg]
        else:
            return False
        if node is None:
            return True
    return False
