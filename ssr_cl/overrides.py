"""Scene overrides: ``--set KEY=VALUE`` and ``ssr_cl.load_scene(path, **overrides)``.

An override changes the parsed TOML of a scene before the loader checks it, so every rule of
docs/scenes.md applies to overridden values too. ``KEY`` is a dotted path: table keys
(``camera.fov_y``), an entry of an array of tables by index (``lights.0.intensity``,
``camera.path.1.position``) or, for entries that have a ``name``, by name
(``materials.floor.roughness``, ``objects.ball.translate``). ``VALUE`` on the command line is
TOML (``0.1``, ``true``, ``[1, 2, 3]``, ``"text"``); a bare word that is not TOML is a string.
No OpenCL here.
"""

from __future__ import annotations

import copy
import re
import tomllib
from typing import Any, Mapping

from ssr_cl.errors import SceneError, UsageError

_BARE_WORD = re.compile(r"[A-Za-z_][\w./#+-]*\Z")


def parse_value(text: str, what: str) -> Any:
    """A ``--set`` value: TOML, or a bare word (``mirror``, ``assets/x.glb``) as a string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        if _BARE_WORD.match(text):
            return text
        raise UsageError(f"{what}: {text!r} is not a TOML value (quote a string: '\"...\"')") from None


def parse_set(items) -> dict[str, Any]:
    """``["camera.fov_y=40", ...]`` -> ``{"camera.fov_y": 40, ...}`` (a later one wins)."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise UsageError(f"--set {item}: expected KEY=VALUE (e.g. camera.fov_y=40)")
        out[key] = parse_value(text.strip(), f"--set {key}")
    return out


def _plain(value: Any) -> Any:
    """Python values as TOML would give them (tuples as lists), so the loader checks them."""
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if hasattr(value, "tolist"):  # numpy arrays and scalars
        return _plain(value.tolist())
    return value


def _entry(items: list, part: str, where: str) -> dict:
    if re.fullmatch(r"-?\d+", part):
        i = int(part)
        if not 0 <= i < len(items):
            raise SceneError(f"{where}: index {i} out of range (there are {len(items)})")
        return items[i]
    named = [x for x in items if isinstance(x, dict) and x.get("name") == part]
    if len(named) != 1:
        names = [x.get("name") for x in items if isinstance(x, dict) and "name" in x]
        what = "no entry" if not named else f"{len(named)} entries"
        raise SceneError(f"{where}: {what} named {part!r} (names: {', '.join(map(str, names)) or 'none'})")
    return named[0]


def apply_overrides(data: Mapping[str, Any], overrides: Mapping[str, Any], source: str) -> dict:
    """A copy of the parsed scene ``data`` with every ``dotted.key: value`` of ``overrides``
    set; a missing table on the way is created (``camera.fov_y`` on a scene with no
    ``[camera]``). Raises ``SceneError`` naming the key when it names nothing."""
    out = copy.deepcopy(dict(data))
    for key, value in overrides.items():
        parts = key.split(".")
        where = f"{source}: override {key}"
        if any(not p for p in parts):
            raise SceneError(f"{where}: empty part in the key")
        node: Any = out
        for depth, part in enumerate(parts[:-1]):
            if isinstance(node, list):
                node = _entry(node, part, where)
            elif isinstance(node, dict):
                if part not in node:
                    node[part] = {}
                node = node[part]
            else:
                raise SceneError(f"{where}: {'.'.join(parts[:depth])} is a value, not a table")
        last = parts[-1]
        if isinstance(node, list):
            parent = ".".join(parts[:-1])
            raise SceneError(f"{where}: {parent} is an array of tables: pick an entry by index or name "
                             f"({parent}.0.{last}, {parent}.NAME.{last})")
        if not isinstance(node, dict):
            raise SceneError(f"{where}: {'.'.join(parts[:-1])} is a value, not a table")
        node[last] = _plain(value)
    return out
