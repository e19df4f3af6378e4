"""ssr-cl: a two-device OpenCL renderer with screen-space reflections.

The main device builds the G-buffer and the lighting, a second device runs the SSR ray march,
and explicit copies with events carry the data between their two contexts. Importing the
package makes no OpenCL call and imports no device module.

The Python API (``ssr_cl.api``, README "Python API")::

    import ssr_cl
    scene = ssr_cl.load_scene("scenes/mirror_floor.toml", camera__fov_y=40)
    frame = ssr_cl.render(scene, width=320, height=180, reference=True)
    frame["RGBA"], frame["N"], frame["Z"]      # (H, W, C) numpy arrays named as in the EXR
    ssr_cl.devices()                           # the OpenCL devices, as `ssr-cl devices`

``ssr_cl.devices`` is also the module of device discovery (``ssr_cl.devices.choose_roles``...);
calling it is ``ssr_cl.api.devices``.
"""

__version__ = "0.1.0"

_API = ("load_scene", "render", "RenderedFrame")


def __getattr__(name):  # PEP 562: the API imports its modules on first use only
    if name in _API:
        from ssr_cl import api

        return getattr(api, name)
    if name == "devices":
        import importlib

        return importlib.import_module("ssr_cl.devices")
    raise AttributeError(f"module 'ssr_cl' has no attribute {name!r}")


def __dir__():
    return sorted([*globals(), *_API, "devices"])
