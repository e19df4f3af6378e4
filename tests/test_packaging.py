"""What an install holds: every subpackage is listed in setup.cfg (a non-editable install has
only those), and the benchmarks run from the repository root when the checkout's ``ssr_cl/``
shadows a non-editable install (it has no ``ssr_cl.kernels``: the sources are found in the
checkout's ``kernels/``)."""

from __future__ import annotations

import configparser
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# Drop setuptools' editable-install finder, then import from the checkout as `python -m` from
# the repository root does: the situation of a non-editable install shadowed by the source tree.
WITHOUT_EDITABLE = """
import runpy, sys
sys.meta_path[:] = [f for f in sys.meta_path if "Editable" not in getattr(f, "__name__", type(f).__name__)]
sys.path_hooks[:] = [h for h in sys.path_hooks if "Editable" not in getattr(h, "__name__", repr(h))]
sys.path_importer_cache.clear()
sys.path.insert(0, sys.argv[1])
import ssr_cl.programs
assert ssr_cl.__file__.startswith(sys.argv[1]), ssr_cl.__file__
assert "ssr.cl" in ssr_cl.programs.kernel_files()
assert "#include" in ssr_cl.programs.kernel_source("ssr")
sys.argv = ["bench.run", "--help"]
runpy.run_module("bench.run", run_name="__main__")
"""


def test_every_subpackage_is_in_setup_cfg():
    cfg = configparser.ConfigParser()
    cfg.read(ROOT / "setup.cfg")
    listed = set(cfg["options"]["packages"].split())
    on_disk = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "ssr_cl").rglob("__init__.py")}
    assert on_disk <= listed, on_disk - listed


def test_bench_runs_from_the_root_over_a_non_editable_install():
    r = subprocess.run([sys.executable, "-c", WITHOUT_EDITABLE, str(ROOT)], capture_output=True, text=True,
                       cwd=ROOT, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "usage" in r.stdout.lower()


def test_sweep_says_in_one_line_why_a_plot_is_skipped(monkeypatch):
    from ssr_cl import sweep

    assert sweep.plot_unavailable() is None  # a dependency: installed with the package
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # as if it were missing
    why = sweep.plot_unavailable()
    assert why.startswith("matplotlib cannot be imported (ModuleNotFoundError") and "\n" not in why
    assert sweep.plot_sweep([], "never.png") is None


def test_matplotlib_is_an_install_dependency():
    cfg = configparser.ConfigParser()
    cfg.read(ROOT / "setup.cfg")
    assert "matplotlib" in cfg["options"]["install_requires"]  # the sweep promises STEM.png


def test_a_second_tree_on_the_path_runs_its_own_kernels(tmp_path):
    """Another revision's ``ssr_cl`` first on PYTHONPATH (``bench.frame_budget --before``) builds
    the kernels beside it, not those of the installed (possibly editable) checkout."""
    import shutil

    tree = tmp_path / "tree"
    shutil.copytree(ROOT / "ssr_cl", tree / "ssr_cl", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(ROOT / "kernels", tree / "kernels")
    marker = "/* this tree's own ssr.cl */\n"
    (tree / "kernels" / "ssr.cl").write_text(marker + (ROOT / "kernels" / "ssr.cl").read_text())
    code = ("import ssr_cl, ssr_cl.programs as p; print(ssr_cl.__file__); print(p.kernel_dir()); "
            "print(p.kernel_source('ssr').startswith('/* this tree'))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tree, timeout=120,
                       env={**__import__("os").environ, "PYTHONPATH": str(tree)})
    assert r.returncode == 0, r.stderr[-2000:]
    package, kernels, own = r.stdout.split("\n")[:3]
    assert Path(package).resolve().is_relative_to(tree.resolve())
    assert Path(kernels).resolve() == (tree / "kernels").resolve()
    assert own == "True"
