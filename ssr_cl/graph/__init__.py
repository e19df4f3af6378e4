"""The frame graph, without a device: the image table, the compiled plan, its description.

- ``images``: every image declared once (``Port``, ``IMAGES``);
- ``region``: the record of what the compaction found (``Region``);
- ``plan``: ``compile_graph`` -> ``Plan`` of ``RunPass``, ``Copy``, ``ReadRecord`` and
  ``ReadBack`` steps over any number of devices;
- ``placement``: ``--place PASS=SPEC`` parsing and the placements of single and hybrid;
- ``describe``: the plan as text (``ssr-cl plan``) and as Graphviz (``--dot``).

None of these import pyopencl.
"""

from ssr_cl.graph.images import IMAGES, Port, ports
from ssr_cl.graph.plan import (
    DEFAULT_GRAPH, HOME, Copy, GraphError, Node, Plan, ReadBack, ReadRecord, RunPass, Stash, Transfer,
    compile_graph,
)
from ssr_cl.graph.region import Region

__all__ = [
    "IMAGES", "Port", "ports", "DEFAULT_GRAPH", "HOME", "Copy", "GraphError", "Node", "Plan",
    "ReadBack", "ReadRecord", "RunPass", "Stash", "Transfer", "compile_graph", "Region",
]
