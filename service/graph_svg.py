"""A causal graph drawn as SVG, in pure Python (no graphviz binary).

The picture is the DBN's two time slices::

      time t                                 explains (t+1, or r_t)
    [ brush            ] ──────────────────► [ brush            ]
    [ action           ] ──────┬───────────► [ reward  H 0.06 -> 0 ]
    [ M0  latch        ] ══════╯  (amber)    [ M0               ]
      brush in Ball(c, r)        ▲
      c = [..], r = 0.05         └── brush (t) feeds the latch

Left: every variable read at time ``t``; right: what it explains (attributes at
``t + 1``, the reward at ``t``, the memory units' next value). Arrows from memory
units are amber and thick; an arrow from a variable to its own next value is dashed.
"""

from __future__ import annotations

from dataclasses import dataclass
from xml.sax.saxutils import escape

from model.graph import CausalGraph, Variable

NODE_W = 360
GAP = 18
LEFT_X = 30
RIGHT_X = 680
TOP = 78
COLORS = {
    "attribute": ("#dbeafe", "#1d4ed8"),
    "action": ("#e5e7eb", "#374151"),
    "reward": ("#dcfce7", "#15803d"),
    "memory": ("#fef3c7", "#b45309"),
}


@dataclass
class _Node:
    var: Variable
    lines: list[str]
    x: float
    y: float = 0.0

    @property
    def height(self) -> float:
        return 16 + 17 * len(self.lines)


def _num(value: float) -> str:
    value = float(value)
    return f"{(0.0 if abs(value) < 5e-7 else value):.3g}"


def _fmt(values: tuple[float, ...] | list[float]) -> str:
    return "[" + ", ".join(_num(v) for v in values) + "]"


def _labels(graph: CausalGraph, var: Variable, side: str) -> list[str]:
    units = {u.id: u for u in graph.memory_units}
    if var.kind == "memory":
        unit = units.get(var.id)
        if unit is None:
            return [f"{var.id}  memory"]
        head = f"{var.id}  memory unit (latch)" if side == "left" else f"{var.id}  next value"
        lines = [head, f"{unit.attribute} entered Ball(c, r)", f"c = {_fmt(unit.center)}",
                 f"r = {_num(unit.radius)}", f"information gain {_num(unit.information_gain)} nats"]
        return lines if side == "left" else lines[:2]
    if var.kind == "attribute":
        title = f"{var.id}  (dim {var.dim})" if var.dim else var.id
    else:
        title = var.id
    lines = [title if side == "left" or var.kind != "attribute" else f"{title}  at t+1"]
    entropy = graph.conditional_entropy.get(var.id)
    if side == "right" and entropy and "markov" in entropy and "final" in entropy:
        lines.append(f"H {_num(entropy['markov'])} -> {_num(entropy['final'])} nats (without -> with memory)")
    return lines


def _stack(nodes: list[_Node]) -> float:
    y = TOP
    for node in nodes:
        node.y = y
        y += node.height + GAP
    return y


def render_svg(graph: CausalGraph, title: str = "Causal graph") -> str:
    """SVG text of ``graph``: memory units with attribute, centre and radius; arrows to what they explain."""
    order = {"attribute": 0, "action": 1, "memory": 2, "reward": 3}
    variables = sorted(graph.variables, key=lambda v: (order.get(v.kind, 9), v.id))
    used_as_parent = {p for v in variables for p in v.parents}
    left = [_Node(v, _labels(graph, v, "left"), LEFT_X) for v in variables
            if v.kind != "reward" and (v.id in used_as_parent or v.kind != "action")]
    right = [_Node(v, _labels(graph, v, "right"), RIGHT_X) for v in variables if v.kind != "action"]
    height = max(_stack(left), _stack(right)) + 60
    width = RIGHT_X + NODE_W + 30
    lpos = {n.var.id: n for n in left}
    rpos = {n.var.id: n for n in right}

    edges = [(p, v.id) for v in variables if v.kind != "action" for p in v.parents if p in lpos and v.id in rpos]
    outgoing: dict[str, list[tuple[str, str]]] = {}
    incoming: dict[str, list[tuple[str, str]]] = {}
    for e in edges:
        outgoing.setdefault(e[0], []).append(e)
        incoming.setdefault(e[1], []).append(e)

    def port(node: _Node, group: list[tuple[str, str]], edge: tuple[str, str]) -> float:
        k = group.index(edge)
        return node.y + node.height * (k + 1) / (len(group) + 1)

    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height:.0f}" '
        f'viewBox="0 0 {width} {height:.0f}" font-family="DejaVu Sans, Helvetica, Arial, sans-serif">',
        "<defs>",
    ]
    for kind, (_, stroke) in COLORS.items():
        out.append(f'<marker id="arrow-{kind}" viewBox="0 0 10 10" refX="10" refY="5" markerWidth="11" '
                   'markerHeight="11" markerUnits="userSpaceOnUse" orient="auto-start-reverse">'
                   f'<path d="M0,0 L10,5 L0,10 z" fill="{stroke}"/></marker>')
    out.append("</defs>")
    out.append(f'<rect width="{width}" height="{height:.0f}" fill="#ffffff"/>')
    out.append(f'<text x="{LEFT_X}" y="32" font-size="20" font-weight="bold" fill="#111827">{escape(title)}</text>')
    out.append(f'<text x="{LEFT_X}" y="60" font-size="14" fill="#4b5563">time t</text>')
    out.append(f'<text x="{RIGHT_X}" y="60" font-size="14" fill="#4b5563">explains (attributes at t+1, reward r_t)'
               "</text>")

    for src, dst in edges:
        a, b = lpos[src], rpos[dst]
        kind = a.var.kind
        stroke = COLORS[kind][1]
        x1, y1 = a.x + NODE_W, port(a, outgoing[src], (src, dst))
        x2, y2 = b.x, port(b, incoming[dst], (src, dst))
        mid = (x1 + x2) / 2
        width_px = 3 if kind == "memory" else 1.6
        dash = ' stroke-dasharray="6 4"' if src == dst else ""
        out.append(f'<path d="M{x1:.1f},{y1:.1f} C{mid:.1f},{y1:.1f} {mid:.1f},{y2:.1f} {x2 - 2:.1f},{y2:.1f}" '
                   f'fill="none" stroke="{stroke}" stroke-width="{width_px}"{dash} stroke-opacity="0.85" '
                   f'marker-end="url(#arrow-{kind})"><title>{escape(src)} -&gt; {escape(dst)}</title></path>')

    for node in left + right:
        fill, stroke = COLORS.get(node.var.kind, ("#ffffff", "#111827"))
        radius = 14 if node.var.kind == "memory" else 4
        out.append(f'<g class="node {node.var.kind}" id="{escape(node.var.id)}-{"t" if node in left else "next"}">')
        out.append(f'<rect x="{node.x}" y="{node.y:.1f}" width="{NODE_W}" height="{node.height:.1f}" rx="{radius}" '
                   f'fill="{fill}" stroke="{stroke}" stroke-width="1.5"/>')
        for i, line in enumerate(node.lines):
            weight = ' font-weight="bold"' if i == 0 else ""
            out.append(f'<text x="{node.x + 12}" y="{node.y + 22 + 17 * i:.1f}" font-size="14"{weight} '
                       f'fill="#111827">{escape(line)}</text>')
        out.append("</g>")

    legend_y = height - 34
    out.append(f'<text x="{LEFT_X}" y="{legend_y:.0f}" font-size="12" fill="#4b5563">'
               "amber: memory units (a latch, on once the attribute has entered Ball(c, r)) and the arrows to "
               "what they explain</text>")
    out.append(f'<text x="{LEFT_X}" y="{legend_y + 16:.0f}" font-size="12" fill="#4b5563">'
               "dashed: a variable's own previous value; H: conditional entropy of the variable given its "
               "parents</text>")
    out.append("</svg>")
    return "\n".join(out) + "\n"
