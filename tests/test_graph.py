"""The frame graph compiles without a device: order, culling, validation, transfers."""

import pytest

from ssr_cl.graph import GraphError, Node, RunPass, Transfer, compile_graph

PORTS = {
    "gbuffer": ((), ("depth", "normal", "position", "albedo", "orm")),
    "lighting": (("depth", "normal", "position", "albedo", "orm"), ("direct",)),
    "pack": (("depth", "normal", "orm", "direct"), ("ssr_depth", "ssr_normal", "ssr_material", "ssr_color")),
    "ssr": (("ssr_depth", "ssr_normal", "ssr_material", "ssr_color"), ("ssr",)),
    "merge": (("direct", "normal", "depth", "albedo", "orm", "ssr"), ("beauty",)),
    "reference": (("depth", "normal", "position", "orm"), ("ref",)),
}


def test_single_device_order_and_culling():
    plan = compile_graph(PORTS, ["beauty"])
    assert plan.passes == ("gbuffer", "lighting", "pack", "ssr", "merge")
    assert plan.culled == ("reference",)
    assert plan.transfers == ()


def test_reference_kept_when_wanted():
    plan = compile_graph(PORTS, ["beauty", "ref"])
    assert "reference" in plan.passes and plan.culled == ()


def test_hybrid_inserts_copies_on_cross_device_edges_only():
    plan = compile_graph(PORTS, ["beauty"], {"main": "dgpu", "ssr": "igpu"})
    crossings = [(t.image, t.src, t.dst) for t in plan.transfers]
    assert crossings == [
        ("ssr_depth", "dgpu", "igpu"),
        ("ssr_normal", "dgpu", "igpu"),
        ("ssr_material", "dgpu", "igpu"),
        ("ssr_color", "dgpu", "igpu"),
        ("ssr", "igpu", "dgpu"),
    ]
    # each copy sits between its producer and its consumer
    steps = list(plan.steps)
    assert steps.index(Transfer("ssr", "igpu", "dgpu")) < steps.index(RunPass("merge", "dgpu"))
    assert steps.index(RunPass("pack", "dgpu")) < steps.index(Transfer("ssr_depth", "dgpu", "igpu"))


def test_no_copies_when_roles_share_a_device():
    plan = compile_graph(PORTS, ["beauty"], {"main": "a", "ssr": "a"})
    assert plan.transfers == ()


def test_missing_pass_is_left_out_of_the_graph():
    ports = {k: v for k, v in PORTS.items() if k not in ("pack", "ssr")}
    ports["merge"] = (("direct", "normal", "depth", "albedo", "orm"), ("beauty",))
    plan = compile_graph(ports, ["beauty"])
    assert plan.passes == ("gbuffer", "lighting", "merge")


def test_errors():
    with pytest.raises(GraphError, match="no pass writes"):
        compile_graph(PORTS, ["nothing"])
    bad = dict(PORTS, lighting=(("depth", "missing"), ("direct",)))
    with pytest.raises(GraphError, match="missing"):
        compile_graph(bad, ["beauty"])
    twice = dict(PORTS, reference=((), ("direct",)))
    with pytest.raises(GraphError, match="written by"):
        compile_graph(twice, ["beauty"])
    cyc = {"a": (("y",), ("x",)), "b": (("x",), ("y",))}
    with pytest.raises(GraphError, match="cycle"):
        compile_graph(cyc, ["x"], graph=(Node("a"), Node("b")))


def test_wanted_images_made_on_the_other_device_come_back():
    ports = dict(PORTS, ssr=(PORTS["ssr"][0], ("ssr", "ssr_status")))
    plan = compile_graph(ports, ["beauty", "ssr_status"], {"main": "main", "ssr": "igpu"})
    assert plan.steps[-1] == Transfer("ssr_status", "igpu", "main")
