"""The frame graph compiles without a device: order, culling, validation, placement on 1, 2
and 3 devices, copies with their regions, records, lag (history) edges, port mismatches."""

import numpy as np
import pytest

from ssr_cl.graph import (IMAGES, Copy, GraphError, Node, Port, ReadBack, ReadRecord, RunPass, Transfer,
                          compile_graph, ports)
from ssr_cl.graph.describe import format_plan, plan_dot
from ssr_cl.graph.placement import parse_place, policy_placement
from ssr_cl.errors import UsageError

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
    assert plan.steps[-3] == Transfer("ssr_status", "igpu", "main")
    assert plan.steps[-2:] == (ReadBack("beauty", "main"), ReadBack("ssr_status", "main"))


# The real graph's ports, from the image table (what build_passes declares for a scene with
# reflections, compaction and the reference).
TABLE = {
    "gbuffer": ((), ports("depth", "normal", "position", "albedo", "orm", "material", "prim")),
    "lighting": (ports("depth", "normal", "position", "albedo", "orm"), ports("direct")),
    "pack": (ports("depth", "normal", "orm", "direct"), ports("ssr_depth", "ssr_normal", "ssr_material", "ssr_color")),
    "compact": (ports("ssr_depth", "ssr_normal", "ssr_material"), ports("ssr_segments", "ssr_region")),
    "ssr": (ports("ssr_depth", "ssr_normal", "ssr_material", "ssr_color", "ssr_segments", "ssr_region"),
            ports("ssr")),
    "merge": (ports("direct", "normal", "depth", "albedo", "orm", "ssr"), ports("beauty")),
    "reference": (ports("depth", "normal", "position", "orm"), ports("ref")),
}
WANTED = ("beauty", "depth", "ssr", "ref")


def _copies(plan):
    return [(c.image, c.src, c.dst) for c in plan.transfers]


def test_every_image_declared_once_with_its_producer():
    producers = {p: name for name, (_, outs) in TABLE.items() for p in (o.name for o in outs)}
    for name, port in IMAGES.items():
        if name in producers:
            assert port.producer == producers[name], name
    assert IMAGES["ssr_region"].record and IMAGES["ssr_region"].elements == 8


def test_one_device_runs_everything_and_copies_nothing():
    plan = compile_graph(TABLE, WANTED)
    assert plan.passes == ("gbuffer", "lighting", "pack", "compact", "ssr", "merge", "reference")
    assert plan.transfers == () and plan.device_keys == ("main",)
    # the region record is read after compaction, just before the SSR that it sizes
    steps = list(plan.steps)
    assert steps.index(ReadRecord("ssr_region", "main")) == steps.index(RunPass("ssr", "main")) - 1
    assert [s.image for s in steps if isinstance(s, ReadBack)] == list(WANTED)


def test_culling_says_why():
    plan = compile_graph(TABLE, ("beauty",))
    assert plan.culled == ("reference",)
    assert "ref" in plan.cull_reasons["reference"]


def test_two_devices_copy_regions_and_fill():
    plan = compile_graph(TABLE, WANTED, {"ssr": "igpu"})
    by_image = {c.image: c for c in plan.transfers}
    assert _copies(plan) == [("ssr_depth", "main", "igpu"), ("ssr_normal", "main", "igpu"),
                             ("ssr_material", "main", "igpu"), ("ssr_color", "main", "igpu"),
                             ("ssr_segments", "main", "igpu"), ("ssr", "igpu", "main")]
    # every input is read at the hit pixel too (material by re-shading), so it crosses for the
    # rows the rays can reach; the reflection comes back for the reflective rows
    assert by_image["ssr_depth"].region == "reach_rows" and by_image["ssr_material"].region == "reach_rows"
    assert by_image["ssr_segments"].region == "segments"
    assert by_image["ssr"].region == "rows" and by_image["ssr"].fill == np.uint16(0)
    assert "ssr_region" not in by_image, "a record reaches the other device through the host"
    assert all(c.lag == 0 for c in plan.transfers)


def test_without_compaction_copies_are_whole():
    table = {k: v for k, v in TABLE.items() if k != "compact"}
    table["ssr"] = (ports("ssr_depth", "ssr_normal", "ssr_material", "ssr_color"), ports("ssr"))
    plan = compile_graph(table, ("beauty",), {"ssr": "igpu"})
    assert all(c.region is None and c.fill is None for c in plan.transfers)
    assert not any(isinstance(s, ReadRecord) for s in plan.steps)


def test_three_devices():
    plan = compile_graph(TABLE, WANTED, {"ssr": "0:1", "reference": "0:2"})
    assert plan.device_keys == ("main", "0:1", "0:2")
    assert plan.passes_on("0:2") == ("reference",)
    to_ref = [c.image for c in plan.transfers if c.dst == "0:2"]
    assert to_ref == ["depth", "normal", "position", "orm"]
    assert ("ref", "0:2", "main") in _copies(plan)  # read back at home
    assert all(c.region is None for c in plan.transfers if "0:2" in (c.src, c.dst))
    steps = list(plan.steps)
    assert steps.index(Copy("ref", "0:2", "main")) < steps.index(ReadBack("ref", "main"))


def test_pass_placement_wins_over_role_and_home_can_move():
    plan = compile_graph(TABLE, ("beauty",), {"main": "dgpu", "ssr": "igpu", "lighting": "igpu"})
    assert plan.devices["lighting"] == "igpu" and plan.devices["gbuffer"] == "dgpu"
    assert plan.home == "dgpu"
    assert ("direct", "igpu", "dgpu") in _copies(plan)  # pack and merge read it at home


def test_lag_is_a_history_edge_across_devices():
    plan = compile_graph(TABLE, WANTED, {"ssr": "igpu", "reference": "cpu"}, lag=1)
    by_image = {c.image: c for c in plan.transfers}
    assert by_image["ssr"].lag == 1 and plan.lagged_passes == {"ssr"}
    assert all(c.lag == 0 for c in plan.transfers if c.image != "ssr")
    assert by_image["ref"].lag == 0, "a pass that is no history input comes back in its own frame"
    # on one device a history edge is an ordinary edge
    assert all(c.lag == 0 for c in compile_graph(TABLE, WANTED, lag=1).transfers)
    # debug outputs of the lagged pass come back with it
    table = dict(TABLE, ssr=(TABLE["ssr"][0], ports("ssr", "ssr_status")))
    plan = compile_graph(table, ("beauty", "ssr_status"), {"ssr": "igpu"}, lag=1)
    assert {c.image: c.lag for c in plan.transfers if c.dst == "main"} == {"ssr": 1, "ssr_status": 1}
    with pytest.raises(GraphError, match="lag"):
        compile_graph(TABLE, WANTED, lag=2)


def test_history_edge_copy_follows_its_producer():
    # merge listed before the SSR: the SSR still runs first (its copy takes this frame's
    # reflection for the next frame), and merge reads the previous frame's
    graph = (Node("gbuffer"), Node("lighting"), Node("pack"), Node("compact"),
             Node("merge", history=("ssr",)), Node("ssr", role="ssr"), Node("reference"))
    plan = compile_graph(TABLE, ("beauty",), {"ssr": "igpu"}, graph=graph, lag=1)
    steps = list(plan.steps)
    back = Copy("ssr", "igpu", "main", "rows", np.uint16(0), 1)
    assert steps.index(RunPass("ssr", "igpu")) < steps.index(back) < steps.index(RunPass("merge", "main"))


def test_port_mismatch_names_both_passes():
    bad = dict(TABLE, merge=((Port("direct", 4, np.float32),) + TABLE["merge"][0][1:], ports("beauty")))
    with pytest.raises(GraphError, match=r"merge reads 'direct' as 4 x float32.*lighting writes it as 3 x float32"):
        compile_graph(bad, ("beauty",))
    half = dict(TABLE, ssr=((Port("ssr_depth", 1, np.float16),) + TABLE["ssr"][0][1:], ports("ssr")))
    with pytest.raises(GraphError, match="ssr reads 'ssr_depth'.*pack writes"):
        compile_graph(half, ("beauty",))


def test_unknown_pass_is_an_error():
    with pytest.raises(GraphError, match="not nodes"):
        compile_graph(dict(TABLE, blur=((), ())), ("beauty",))


def test_place_parsing():
    assert parse_place(["ssr=0:1", "reference = cpu"]) == {"ssr": "0:1", "reference": "cpu"}
    for bad, word in (["ssr"], "PASS=SPEC"), (["blur=0:1"], "unknown pass"), (["ssr=1", "ssr=2"], "twice"):
        with pytest.raises(UsageError, match=word):
            parse_place(bad)
    assert policy_placement(True, {}) == {"ssr": "ssr"}
    assert policy_placement(True, {"ssr": "0:2"}) == {"ssr": "0:2"}
    assert policy_placement(False, {"reference": "main"}) == {}


def test_description_and_dot_name_every_step():
    plan = compile_graph(TABLE, WANTED, {"ssr": "0:1", "reference": "0:2"}, lag=1)
    text = format_plan(plan, 64, 40)
    assert "copy ssr_depth" in text and "main -> 0:1" in text and "lag 1" in text
    assert "read back on main" in text and "0:2 -> main" in text
    dot = plan_dot(plan, 64, 40)
    assert dot.startswith("digraph") and dot.count("subgraph cluster_") == 3
    assert '"pack" -> "ssr"' in dot and "style=dashed" in dot


@pytest.mark.parametrize("wanted", [("beauty",), ("beauty", "ssr", "ssr_status")], ids=["beauty", "with-ssr-aovs"])
def test_grouping_by_device_moves_the_steps_but_copies_the_same(wanted):
    """``group_by_device`` (contexts of one device): the home device's merge comes right after
    its own passes, the lagged reflection's upload before it and its Stash (this frame's
    download) right after the SSR pass; the same copies as in graph order, each once, and a
    lagged wanted image comes home once (a history copy is not made twice)."""
    from ssr_cl.graph import Stash

    table = dict(TABLE, ssr=(TABLE["ssr"][0], ports("ssr", "ssr_status")))
    placement = {"ssr": "igpu"}
    plain = compile_graph(table, wanted, placement, lag=1)
    grouped = compile_graph(table, wanted, placement, lag=1, group_by_device=True)
    assert grouped.grouped and not plain.grouped
    for plan in (plain, grouped):
        copies = [(c.image, c.src, c.dst, c.lag) for c in plan.transfers]
        assert len(copies) == len(set(copies))
        stashes = [s.copy for s in plan.steps if isinstance(s, Stash)]
        assert sorted(stashes, key=str) == sorted([c for c in plan.transfers if c.lag], key=str)
        steps = list(plan.steps)
        for s in plan.steps:
            if isinstance(s, Stash):  # right after its producer, before the copy that uploads it
                producer = RunPass(plan.producers[s.image], s.copy.src)
                assert steps.index(producer) < steps.index(s)
    assert sorted(plain.transfers, key=str) == sorted(grouped.transfers, key=str)
    runs = [s.pass_name for s in grouped.steps if isinstance(s, RunPass)]
    assert runs.index("merge") < runs.index("ssr")
    assert [s.pass_name for s in plain.steps if isinstance(s, RunPass)].index("ssr") < \
        [s.pass_name for s in plain.steps if isinstance(s, RunPass)].index("merge")
    up = next(c for c in grouped.transfers if c.image == "ssr" and c.lag)
    assert list(grouped.steps).index(up) < list(grouped.steps).index(RunPass("merge", "main"))
    # on one device key there is nothing to group: the plan is the graph order's
    assert compile_graph(table, wanted, lag=1, group_by_device=True).steps == compile_graph(table, wanted, lag=1).steps


@pytest.mark.parametrize("lag", [0, 1])
@pytest.mark.parametrize("grouped", [False, True])
def test_a_record_is_read_just_before_the_first_step_that_needs_it(lag, grouped):
    """The region record is a blocking read on the host: it comes after its producer and right
    before the first step that needs it (the SSR pass it sizes, a copy of this frame's image it
    bounds, a Stash), so that the steps which do not need it are queued on the device while the
    host waits: at lag 1 on contexts of one device the merge and the lagged reflection's upload
    go before it."""
    from ssr_cl.graph import Stash

    placement = {"ssr": "igpu"}
    plan = compile_graph(TABLE, ("beauty",), placement, lag=lag, group_by_device=grouped)
    steps = list(plan.steps)
    read = steps.index(ReadRecord("ssr_region", "main"))
    assert steps.index(RunPass("compact", "main")) < read

    def needs(step) -> bool:
        if isinstance(step, RunPass):
            return any(plan.ports[i].record for i in plan.inputs[step.pass_name] if i in plan.ports)
        if isinstance(step, Copy):
            return step.region is not None and not step.lag
        return isinstance(step, Stash) and step.copy.region is not None

    first = next(i for i, s in enumerate(steps) if i > read and needs(s))
    assert first == read + 1
    assert not any(needs(s) for s in steps[:read])
    if lag and grouped:
        assert steps.index(RunPass("merge", "main")) < read
