"""Procedural scenes made for one measurement each, shared by the tests and the benchmarks."""

from __future__ import annotations

from ssr_cl.scene import scene_from_dict


def growing_mirror(side: float, width: int = 64, height: int = 48, fill: bool = False):
    """A rough floor, a square mirror of side ``side`` metres on it, two boxes to reflect.

    ``side = 0``: no mirror at all. ``fill``: the camera looks down steeply enough that the
    floor fills the image, so a mirror as large as the floor makes every pixel reflective.
    """
    objects = [
        {"mesh": "plane", "size": [40.0, 40.0], "material": "rough"},
        {"mesh": "box", "extents": [0.6, 1.2, 0.6], "translate": [-1.0, 0.6, -1.2], "material": "red"},
        {"mesh": "box", "extents": [0.5, 0.8, 0.5], "translate": [1.1, 0.4, -0.8], "material": "red"},
    ]
    if side > 0:
        objects.append({"mesh": "plane", "size": [side, side], "translate": [0.0, 0.002, 0.0],
                        "material": "mirror"})
    camera = ({"position": [0.0, 4.0, 1.6], "look_at": [0.0, 0.0, -0.2]} if fill else
              {"position": [0.0, 3.5, 3.5], "look_at": [0.0, 0.0, -0.3]})
    return scene_from_dict({
        "camera": {**camera, "width": width, "height": height, "fov_y": 60.0},
        "lights": [{"type": "point", "position": [1.0, 4.0, 2.0], "intensity": 30.0}],
        "materials": [
            {"name": "rough", "base_color": [0.5, 0.5, 0.5], "roughness": 0.9},
            {"name": "mirror", "base_color": [0.9, 0.9, 0.9], "roughness": 0.0, "metalness": 1.0},
            {"name": "red", "base_color": [0.8, 0.1, 0.1], "roughness": 0.8},
        ],
        "objects": objects,
    })
