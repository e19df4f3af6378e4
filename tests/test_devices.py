"""Device discovery, SPEC parsing and role choice (ssr_cl.devices).

SPEC and role tests run on fake DeviceInfo lists (no OpenCL). Tests on real PoCL devices run in
subprocesses, because POCL_DEVICES is read once per process when PoCL loads.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import textwrap
import warnings

import pytest

from ssr_cl.devices import (
    CpuSplitWarning,
    DeviceInfo,
    choose_roles,
    configure_cpu_split,
    describe_devices,
    devices_as_json,
    resolve_spec,
    strength,
)
from ssr_cl.errors import DeviceError

GiB = 2**30
POCL = "Portable Computing Language"


def dev(index, name, type="cpu", platform=POCL, cu=4, mhz=2000, unified=None, mem=8 * GiB):
    if unified is None:
        unified = type == "cpu"
    return DeviceInfo(
        index=index,
        platform_index=int(index.split(":")[0]),
        platform_name=platform,
        name=name,
        type=type,
        compute_units=cu,
        global_mem=mem,
        max_alloc=mem // 4,
        host_unified_memory=unified,
        opencl_version="OpenCL 3.0",
        max_clock_mhz=mhz,
        cl_device=None,
    )


# A laptop: NVIDIA dGPU, Intel iGPU, PoCL CPU.
DGPU = dev("0:0", "NVIDIA GeForce RTX 3060 Laptop GPU", "gpu", "NVIDIA CUDA", cu=30, mhz=1700, unified=False)
IGPU = dev("1:0", "Intel(R) UHD Graphics 770", "gpu", "Intel(R) OpenCL Graphics", cu=32, mhz=1450, unified=True)
CPU = dev("2:0", "pthread-12th Gen Intel(R) Core(TM) i7", "cpu", POCL, cu=16, mhz=4700)
LAPTOP = [DGPU, IGPU, CPU]

TWIN = [dev("0:0", "pthread-AMD EPYC"), dev("0:1", "pthread-AMD EPYC")]
SPLIT = [dev("0:0", "basic-AMD EPYC", cu=1), dev("0:1", "pthread-AMD EPYC", cu=1)]


# ------------------------------------------------------------------ SPEC parsing


def test_spec_indices():
    assert resolve_spec("1:0", LAPTOP) is IGPU
    assert resolve_spec(" 0:1 ", TWIN) is TWIN[1]
    assert resolve_spec("2", LAPTOP) is CPU  # platform with one device


def test_spec_platform_with_several_devices_is_an_error():
    with pytest.raises(DeviceError, match=r"platform 0 has 2 devices \(0:0 pthread-AMD EPYC, 0:1 pthread-AMD EPYC\); use P:D"):
        resolve_spec("0", TWIN, "--ssr-device")


def test_spec_bad_indices():
    with pytest.raises(DeviceError, match=r"--main-device '3:0': no device 3:0; devices: 0:0 NVIDIA"):
        resolve_spec("3:0", LAPTOP, "--main-device")
    with pytest.raises(DeviceError, match="no platform 7"):
        resolve_spec("7", LAPTOP)


def test_spec_substring_device_and_platform_case_insensitive():
    assert resolve_spec("rtx", LAPTOP) is DGPU
    assert resolve_spec("uhd", LAPTOP) is IGPU
    assert resolve_spec("portable", LAPTOP) is CPU  # platform name
    assert resolve_spec("CUDA", LAPTOP) is DGPU


def test_spec_ambiguous_lists_devices_on_one_line():
    with pytest.raises(DeviceError) as e:
        resolve_spec("pthread", TWIN, "--main-device")
    msg = str(e.value)
    assert msg == (
        "--main-device 'pthread': matches 2 devices "
        "(0:0 pthread-AMD EPYC, 0:1 pthread-AMD EPYC); use P:D"
    )
    assert "\n" not in msg


def test_spec_no_match_lists_devices():
    with pytest.raises(DeviceError) as e:
        resolve_spec("radeon", LAPTOP, "--ssr-device")
    msg = str(e.value)
    assert msg.startswith("--ssr-device 'radeon': matches no device")
    assert "0:0 NVIDIA" in msg and "1:0 Intel" in msg and "2:0 pthread" in msg and "\n" not in msg


def test_spec_empty_and_no_devices():
    with pytest.raises(DeviceError, match="empty"):
        resolve_spec("", LAPTOP)
    with pytest.raises(DeviceError, match="pocl-binary-distribution"):
        resolve_spec("gpu", [])


def test_spec_kinds():
    assert resolve_spec("igpu", LAPTOP) is IGPU
    assert resolve_spec("dgpu", LAPTOP) is DGPU
    assert resolve_spec("IGPU", LAPTOP) is IGPU
    assert resolve_spec("gpu", LAPTOP) is DGPU  # both GPUs match: the strongest, no error
    assert resolve_spec("cpu", LAPTOP) is CPU
    with pytest.raises(DeviceError, match=r"'igpu': no integrated GPU .*devices: 0:0"):
        resolve_spec("igpu", TWIN)
    with pytest.raises(DeviceError, match="no GPU"):
        resolve_spec("gpu", TWIN)


def test_kind_picks_strongest_of_several():
    small = dev("0:0", "dGPU small", "gpu", "X", cu=10, mhz=1000, unified=False)
    big = dev("0:1", "dGPU big", "gpu", "X", cu=40, mhz=1000, unified=False)
    assert resolve_spec("dgpu", [small, big]) is big
    assert resolve_spec("cpu", TWIN) is TWIN[0]  # a tie goes to the first listed


def test_strength_order():
    acc = dev("3:0", "FPGA", "accelerator", "X", cu=1000, mhz=9999)
    ranked = sorted([CPU, acc, IGPU, DGPU], key=strength, reverse=True)
    assert ranked == [DGPU, IGPU, acc, CPU]


# ------------------------------------------------------------------ roles


def test_roles_dgpu_igpu():
    r = choose_roles(LAPTOP)
    assert (r.main, r.ssr) == (DGPU, IGPU)
    assert "integrated" in r.reason and not r.same_device
    assert r.role_of(CPU) == "-"


def test_roles_gpu_cpu():
    r = choose_roles([CPU, DGPU])
    assert (r.main, r.ssr) == (DGPU, CPU)


def test_roles_cpu_only_same_device():
    r = choose_roles([CPU])
    assert r.main is CPU and r.ssr is CPU and r.same_device
    assert r.role_of(CPU) == "main+ssr"
    assert "second context" in r.reason


def test_roles_twin_pthread():
    r = choose_roles(TWIN)
    assert (r.main, r.ssr) == (TWIN[0], TWIN[1])


def test_roles_cpu_split_basic_main_pthread_ssr():
    # PoCL lists them in driver order; try both orders.
    for devs in (SPLIT, SPLIT[::-1]):
        r = choose_roles(devs)
        assert r.main.name.startswith("basic-") and r.ssr.name.startswith("pthread-")
        assert "CPU split" in r.reason


def test_roles_split_with_explicit_main_avoids_basic_for_ssr():
    r = choose_roles(SPLIT, main_spec="basic")
    assert r.ssr.name.startswith("pthread-")
    r = choose_roles(SPLIT, ssr_spec="pthread")
    assert r.main.name.startswith("basic-")


def test_roles_explicit_specs_override():
    r = choose_roles(LAPTOP, main_spec="cpu", ssr_spec="dgpu")
    assert (r.main, r.ssr) == (CPU, DGPU)
    assert "command line" in r.reason
    r = choose_roles(LAPTOP, main_spec="igpu")
    assert r.main is IGPU and r.ssr is DGPU
    r = choose_roles(LAPTOP, ssr_spec="2:0")
    assert r.main is DGPU and r.ssr is CPU
    r = choose_roles(LAPTOP, main_spec="0:0", ssr_spec="0:0")
    assert r.same_device


def test_roles_bad_spec_names_the_flag():
    with pytest.raises(DeviceError, match=r"^--ssr-device 'pthread': matches 2 devices"):
        choose_roles(TWIN, ssr_spec="pthread")
    with pytest.raises(DeviceError, match=r"^--main-device 'igpu'"):
        choose_roles(TWIN, main_spec="igpu")


# ------------------------------------------------------------------ output


def test_describe_and_json():
    r = choose_roles(LAPTOP)
    text = describe_devices(LAPTOP, r)
    lines = text.splitlines()
    assert lines[0].split()[:3] == ["index", "type", "CUs"]
    assert len([l for l in lines if l[:3] in ("0:0", "1:0", "2:0")]) == 3
    assert "main" in lines[1] and lines[2].rstrip().endswith("ssr") and lines[3].rstrip().endswith("-")
    assert r.reason in text
    j = devices_as_json(LAPTOP, r)
    json.dumps(j)
    assert [d["role"] for d in j["devices"]] == ["main", "ssr", "-"]
    assert j["devices"][1]["kind"] == "igpu" and j["devices"][1]["host_unified_memory"] is True
    assert j["roles"] == {"main": "0:0", "ssr": "1:0", "same_device": False, "reason": r.reason}
    one = choose_roles([CPU])
    assert describe_devices([CPU], one).splitlines()[1].rstrip().endswith("main+ssr")


# ------------------------------------------------------------------ --cpu-split (no OpenCL)


def test_configure_cpu_split_sets_env():
    env = {}
    configure_cpu_split(env)
    assert env == {"POCL_DEVICES": "basic pthread", "POCL_MAX_PTHREAD_COUNT": "1"}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        configure_cpu_split(env)  # twice: harmless, silent


def test_configure_cpu_split_leaves_user_setting():
    env = {"POCL_DEVICES": "pthread pthread"}
    with pytest.warns(CpuSplitWarning, match="already set to 'pthread pthread'"):
        configure_cpu_split(env)
    assert env == {"POCL_DEVICES": "pthread pthread"}


def test_import_makes_no_opencl_call():
    code = (
        "import sys, ssr_cl.devices; "
        "print(any('libpocl' in l for l in open('/proc/self/maps')))"
    )
    out = _run(code, {})
    assert out.strip() == "False"


# ------------------------------------------------------------------ real PoCL devices

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _run(code: str, env_changes: dict[str, str | None]) -> str:
    env = dict(os.environ)
    for k in ("POCL_DEVICES", "POCL_MAX_PTHREAD_COUNT", "PYOPENCL_CTX"):
        env.pop(k, None)
    for k, v in env_changes.items():
        if v is None:
            env.pop(k, None)
        else:
            env[k] = v
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    p = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)], env=env, capture_output=True, text=True, timeout=120
    )
    assert p.returncode == 0, p.stderr
    return p.stdout


def _pocl_present():
    try:
        import pyopencl  # noqa: F401
    except ImportError:
        return False
    return True


needs_cl = pytest.mark.skipif(not _pocl_present(), reason="pyopencl not installed")


@needs_cl
def test_real_two_pthread_devices():
    out = _run(
        """
        import json, os
        from ssr_cl.devices import Device, build_problem, list_devices, resolve_spec, choose_roles, configure_cpu_split, describe_devices
        from ssr_cl.errors import DeviceError
        pocl = [d for d in list_devices() if d.is_pocl and build_problem(d) is None]
        devs = [d for d in pocl if d.platform_index == pocl[0].platform_index]
        res = {"names": [d.name for d in devs], "index": [d.index for d in devs]}
        try:
            resolve_spec("pthread", devs, "--main-device")
        except DeviceError as e:
            res["ambiguous"] = str(e)
        a, b = Device.open(devs[0]), Device.open(devs[0])
        res["two_contexts"] = a.context != b.context and a.queue != b.queue
        res["same_device"] = a.info == b.info
        res["repr"] = repr(a)
        import pyopencl as cl
        res["profiling"] = bool(a.queue.properties & cl.command_queue_properties.PROFILING_ENABLE)
        res["text"] = describe_devices(devs, choose_roles(devs))
        del os.environ["POCL_DEVICES"]
        try:
            configure_cpu_split()
        except DeviceError as e:
            res["too_late"] = str(e)
        print(json.dumps(res))
        """,
        {"POCL_DEVICES": "pthread pthread"},
    )
    res = json.loads(out)
    assert len(res["names"]) == 2 and res["names"][0] == res["names"][1]
    assert res["names"][0].startswith("pthread-")
    assert res["ambiguous"].startswith("--main-device 'pthread': matches 2 devices (")
    assert res["ambiguous"].endswith("; use P:D")
    assert all(i in res["ambiguous"] for i in res["index"])
    assert res["two_contexts"] and res["same_device"] and res["profiling"]
    assert res["repr"].startswith("<Device ")
    assert "main" in res["text"] and "ssr" in res["text"]
    assert res["too_late"] == "--cpu-split must be set before any OpenCL device is opened (PoCL is loaded already and has read POCL_DEVICES)"


@needs_cl
def test_real_cpu_split():
    out = _run(
        """
        import json, os
        from ssr_cl.devices import build_problem, configure_cpu_split, list_devices, choose_roles
        configure_cpu_split()
        pocl = [d for d in list_devices() if d.is_pocl and build_problem(d) is None]
        devs = [d for d in pocl if d.platform_index == pocl[0].platform_index]
        r = choose_roles(list_devices())
        print(json.dumps({"drivers": sorted(d.pocl_driver for d in devs), "main": r.main.pocl_driver,
                          "ssr": r.ssr.pocl_driver, "env": os.environ["POCL_MAX_PTHREAD_COUNT"]}))
        """,
        {},
    )
    res = json.loads(out)
    assert res["drivers"] == ["basic", "pthread"]  # per PoCL platform (a machine may have two)
    assert (res["main"], res["ssr"]) == ("basic", "pthread")
    assert res["env"] == "1"


def test_platform_version_is_shown_short_in_the_table():
    from ssr_cl.devices import short_platform_version

    assert short_platform_version("OpenCL 3.0 PoCL 3.0-rc2  Linux, Release, RELOC, LLVM 14.0.6") == "PoCL 3.0-rc2"
    assert short_platform_version("OpenCL 3.0 PoCL 3.1+debian  Linux, None+Asserts") == "PoCL 3.1+debian"
    assert short_platform_version("OpenCL 3.0 CUDA 12.4.131") == "CUDA 12.4.131"
    assert short_platform_version("OpenCL 1.2") == "OpenCL 1.2"
    assert short_platform_version("weird   text") == "weird text"
    a = dataclasses.replace(CPU, platform_version="OpenCL 3.0 PoCL 3.0-rc2  Linux, Release")
    b = dataclasses.replace(CPU, index="3:0", platform_index=3, platform_version="OpenCL 3.0 PoCL 3.1+debian  Linux")
    lines = describe_devices([a, b], None).splitlines()
    assert "(PoCL 3.0-rc2)" in lines[1] and "(PoCL 3.1+debian)" in lines[2]
    assert devices_as_json([a], None)["devices"][0]["platform_version"].startswith("OpenCL 3.0 PoCL 3.0-rc2")


# ------------------------------------------------------------------ a device whose compiler builds nothing


def _failing(monkeypatch, *indices, why="unknown target CPU 'generic'"):
    """Make ``build_problem`` report ``why`` for the fakes of ``indices`` (as PyPI's PoCL 3.0-rc2
    does on a CPU its LLVM 14 does not know, such as an AMD Zen 5)."""
    from ssr_cl import devices as devmod

    monkeypatch.setattr(devmod, "build_problem", lambda d: why if d.index in indices else None)


def test_a_stand_in_device_has_no_build_problem():
    from ssr_cl.devices import build_problem

    assert build_problem(CPU) is None  # cl_device=None: nothing to probe


def test_auto_roles_pass_over_a_device_that_cannot_build(monkeypatch):
    _failing(monkeypatch, "0:0")
    r = choose_roles(LAPTOP)
    assert (r.main.index, r.ssr.index) == ("1:0", "2:0")  # the dGPU would be main
    _failing(monkeypatch, "1:0")
    assert choose_roles(LAPTOP).ssr.index == "2:0"  # the iGPU would be ssr
    _failing(monkeypatch, "0:1")
    r = choose_roles(TWIN)
    assert r.main.index == r.ssr.index == "0:0"  # two contexts on the one that builds


def test_naming_a_device_that_cannot_build_is_a_clear_error(monkeypatch):
    _failing(monkeypatch, "2:0")
    with pytest.raises(DeviceError, match=r"^--ssr-device 2:0: .*unknown target CPU 'generic'.*pocl-opencl-icd"):
        choose_roles(LAPTOP, ssr_spec="2:0")
    with pytest.raises(DeviceError, match=r"^--main-device 2:0: "):
        choose_roles(LAPTOP, main_spec="cpu")
    assert choose_roles(LAPTOP, main_spec="0:0").ssr.index == "1:0"  # the others as before


def test_no_device_that_builds_says_why_for_each(monkeypatch):
    _failing(monkeypatch, "0:0", "0:1")
    with pytest.raises(DeviceError, match=r"^no OpenCL device here can build kernels: 0:0 .*; 0:1 .*newer LLVM") as e:
        choose_roles(TWIN)
    assert "\n" not in str(e.value)


def test_the_table_marks_a_device_that_cannot_build(monkeypatch):
    from ssr_cl import devices as devmod

    _failing(monkeypatch, "0:1")
    usable, problems = devmod.buildable(TWIN)
    assert [d.index for d in usable] == ["0:0"] and problems == {"0:1": "unknown target CPU 'generic'"}
    lines = describe_devices(TWIN, choose_roles(TWIN), problems).splitlines()
    assert lines[1].rstrip().endswith("main+ssr") and lines[2].rstrip().endswith("cannot build kernels")
    assert any(l.startswith("cannot build kernels: 0:1 pthread-AMD EPYC") for l in lines)
    j = devices_as_json(TWIN, choose_roles(TWIN), problems)
    assert [d["build_problem"] for d in j["devices"]] == [None, "unknown target CPU 'generic'"]


def test_roles_take_the_problems_already_found_without_probing_again(monkeypatch):
    """``ssr-cl devices`` probes each device once (its table needs the verdicts too) and hands
    them to ``choose_roles``, which then builds nothing itself."""
    from ssr_cl import devices as devmod

    def no_probe(d):
        raise AssertionError(f"probed {d.index} again")

    monkeypatch.setattr(devmod, "build_problem", no_probe)
    problems = {"0:0": "unknown target CPU 'generic'"}
    r = choose_roles(LAPTOP, problems=problems)
    assert (r.main.index, r.ssr.index) == ("1:0", "2:0")  # as when the probe itself says so
    with pytest.raises(DeviceError, match=r"^--main-device 0:0: .*unknown target CPU"):
        choose_roles(LAPTOP, main_spec="0:0", problems=problems)
    assert choose_roles(LAPTOP, problems={}).main.index == "0:0"


def test_the_devices_command_probes_each_device_once(monkeypatch, capsys):
    from ssr_cl import cli
    from ssr_cl import devices as devmod

    calls = []
    monkeypatch.setattr(devmod, "build_problem", lambda d: calls.append(d.index))
    monkeypatch.setattr(cli, "_list_devices", lambda args: (devmod, list(LAPTOP)))
    args = cli.build_parser().parse_args(["devices"])
    assert cli.cmd_devices(args) == 0
    assert sorted(calls) == sorted(d.index for d in LAPTOP)
    assert "main" in capsys.readouterr().out


def test_real_devices_are_probed_in_one_line():
    """Every device listed here: its probe says None or one line (never raises)."""
    from ssr_cl import devices as devmod

    try:
        found = devmod.list_devices()
    except DeviceError:
        pytest.skip("no OpenCL here")
    for d in found:
        why = devmod.build_problem(d)
        assert why is None or (isinstance(why, str) and why and "\n" not in why), (d.index, why)


def test_placing_a_pass_on_a_device_that_cannot_build_is_a_clear_error(monkeypatch):
    from ssr_cl.devices import resolve_placement

    _failing(monkeypatch, "2:0")
    roles = choose_roles(LAPTOP)
    with pytest.raises(DeviceError, match=r"^--place reference=2:0: 2:0 .*unknown target CPU"):
        resolve_placement({"reference": "2:0"}, LAPTOP, roles)
    assert resolve_placement({"reference": "1:0"}, LAPTOP, roles, hybrid=True)[0] == (("reference", "ssr"),)
