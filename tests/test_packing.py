"""Packs (``ssr_cl.graph.packing``), without a device: which images of an edge go as one copy,
their layout, and when plans disagree."""

from dataclasses import replace

import pytest

from ssr_cl.graph import IMAGES, compile_graph, ports
from ssr_cl.graph.packing import common_groups, edge_groups, layout, same_edge_copies
from ssr_cl.graph.plan import Copy, RunPass

TABLE = {
    "gbuffer": ((), ports("depth", "normal", "position", "albedo", "orm")),
    "lighting": (ports("depth", "normal", "position", "albedo", "orm"), ports("direct")),
    "pack": (ports("depth", "normal", "orm", "direct"), ports("ssr_depth", "ssr_normal", "ssr_material", "ssr_color")),
    "compact": (ports("ssr_depth", "ssr_normal", "ssr_material"), ports("ssr_segments", "ssr_region")),
    "ssr": (ports("ssr_depth", "ssr_normal", "ssr_material", "ssr_color", "ssr_segments", "ssr_region"),
            ports("ssr")),
    "merge": (ports("direct", "normal", "depth", "albedo", "orm", "ssr"), ports("beauty")),
}
INPUTS = ("ssr_depth", "ssr_normal", "ssr_material", "ssr_color")


def _plan(lag=0, **devices):
    return compile_graph(TABLE, ("beauty",), {"ssr": "igpu", **devices}, lag=lag)


@pytest.mark.parametrize("lag", [0, 1])
def test_the_ssr_inputs_go_as_one_pack_and_the_segment_list_on_its_own(lag):
    plan = _plan(lag)
    groups = edge_groups(plan)
    # the four planar inputs carry the same rows (reach_rows); the segment list is a list, and
    # the reflection coming back is one image (and has rows to fill)
    assert groups == {("main", "igpu"): INPUTS}
    assert ("igpu", "main") not in groups


def test_a_pass_of_the_source_between_copies_splits_them():
    steps = (Copy("ssr_depth", "a", "b", "reach_rows"), RunPass("x", "a"),
             Copy("ssr_normal", "a", "b", "reach_rows"), RunPass("y", "b"))
    assert same_edge_copies(steps, 0) == [steps[0]]
    plan = replace(_plan(), steps=steps)
    assert edge_groups(plan) == {}  # one image before the pass: nothing to pack


def test_layout_aligns_every_image_and_never_overlaps():
    w, h = 33, 7  # odd sizes: no image is a multiple of the alignment
    pack = layout(("main", "igpu"), INPUTS, IMAGES, w, h, 512)
    ends = [o + s for o, s in zip(pack.offsets, pack.sizes)]
    assert all(o % 512 == 0 for o in pack.offsets)
    assert all(end <= nxt for end, nxt in zip(ends, pack.offsets[1:]))
    assert pack.sizes == tuple(IMAGES[n].nbytes(w, h) for n in INPUTS)
    assert ends[-1] <= pack.nbytes < ends[-1] + 512
    assert pack.label == "+".join(INPUTS)
    with pytest.raises(ValueError):
        layout(("a", "b"), INPUTS, IMAGES, w, h, 0)


def test_plans_that_group_an_edge_differently_pack_nothing_there():
    a = _plan()
    assert common_groups([a, _plan(1)]) == {("main", "igpu"): INPUTS}  # lag 1 leaves these lag 0
    b = replace(a, steps=tuple(s for s in a.steps if not (isinstance(s, Copy) and s.image == "ssr_color")))
    assert edge_groups(b) == {("main", "igpu"): INPUTS[:3]}
    assert common_groups([a, b]) == {}
    one_device = compile_graph(TABLE, ("beauty",))
    assert common_groups([one_device, a]) == {("main", "igpu"): INPUTS}  # copies nothing: no say


def test_an_image_is_in_one_pack_a_device():
    a = _plan()
    other = replace(a, steps=tuple(replace(s, dst="cpu") if isinstance(s, Copy) and s.dst == "igpu" else s
                                   for s in a.steps))
    groups = common_groups([a, other])
    assert len(groups) == 1  # main's images can be sub-buffers of one buffer only


def test_the_plan_printout_says_which_copies_go_as_one():
    from ssr_cl.graph.describe import format_plan

    text = format_plan(_plan(), 64, 40)
    packed = [line for line in text.splitlines() if "in a pack of 4" in line]
    assert [line.split()[2] for line in packed] == list(INPUTS)
    assert "in a pack" not in next(line for line in text.splitlines() if "ssr_segments" in line)
    # the pack, the segment list; the reflection back
    assert text.splitlines()[-1].endswith("main -> igpu 2, igpu -> main 1")
