"""docs/scenes.md is the loader's own list: every key that ``ssr_cl/scene.py`` accepts is
documented in its section with the loader's default, no documented key is unknown to it, and
every TOML example in the page loads."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest

from ssr_cl import scene as sc

ROOT = Path(__file__).resolve().parent.parent
DOC = (ROOT / "docs" / "scenes.md").read_text(encoding="utf-8")

# heading of a section -> (the keys the loader accepts there, their defaults)
SECTIONS = {
    "`[camera]`": {**sc.DEFAULTS["camera"], "path": None},
    "`[[camera.path]]`": {k: f"`[camera].{k}`" for k in sc.CAMERA_KEY_KEYS},
    "`[environment]`": sc.DEFAULTS["environment"],
    "`[[lights]]`": sc.DEFAULTS["light"],
    "`[[materials]]`": sc.DEFAULTS["material"],
    "`[[objects]]`": sc.DEFAULTS["object"],
    **{f'`mesh = "{p}"`': sc.DEFAULTS[p] for p in sc.PRIMITIVES},
}


def _tables():
    """heading -> {key: default cell} from the page's markdown tables."""
    out, heading = {}, None
    for line in DOC.splitlines():
        m = re.match(r"#+ (.*)", line)
        if m:
            heading = m.group(1).strip()
            continue
        m = re.match(r"\| `([a-z_]+)` \| ([^|]*) \| ([^|]*) \|", line)
        if m and heading:
            out.setdefault(heading, {})[m.group(1)] = m.group(3).strip()
    return out


def test_every_top_level_table_has_a_section():
    headings = {h.strip("`[]") for h in SECTIONS}
    assert set(sc.TOP_LEVEL_KEYS) <= headings


@pytest.mark.parametrize("heading", list(SECTIONS))
def test_every_accepted_key_is_documented_with_its_default(heading):
    documented = _tables().get(heading, {})
    accepted = SECTIONS[heading]
    assert set(documented) == set(accepted), (heading, set(accepted) ^ set(documented))
    for key, default in accepted.items():
        cell = documented[key]
        if default is None:
            assert cell.startswith(("required", "none")), (heading, key, cell)
        elif isinstance(default, str) and default.startswith("`["):
            assert cell == default, (heading, key, cell)
        else:
            value = tomllib.loads(f"v = {cell.strip('`')}")["v"]
            want = list(default) if isinstance(default, tuple) else default
            assert value == want, (heading, key, cell, default)


def test_the_loader_rejects_what_the_page_does_not_list():
    with pytest.raises(sc.SceneError, match=r"camera\.zoom: unknown key"):
        sc.scene_from_dict({"camera": {"zoom": 2}, "objects": [{"mesh": "box"}]}, "t.toml")
    with pytest.raises(sc.SceneError, match="radius: unknown key for mesh 'box'"):
        sc.scene_from_dict({"objects": [{"mesh": "box", "radius": 1.0}]}, "t.toml")


def test_every_example_loads():
    blocks = re.findall(r"```toml\n(.*?)```", DOC, flags=re.S)
    assert len(blocks) >= 8
    for text in blocks:
        data = tomllib.loads(text)
        data.setdefault("objects", [{"mesh": "box"}])
        names = {o.get("material") for o in data["objects"]} - {None}
        have = {m["name"] for m in data.get("materials", [])}
        data.setdefault("materials", []).extend({"name": n} for n in sorted(names - have))
        s = sc.scene_from_dict(data, "example.toml", ROOT / "scenes")
        assert s.n_triangles > 0
