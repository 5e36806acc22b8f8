"""
SUMO plain-XML road networks for the three INTERACTION families, with seeded geometry.

Each builder returns a :class:`PlainNetwork` (nodes, edges, optional roundabout) and the routes
(from edge, to edge) that traffic may take. Sizes follow the real scenes: 100-200 m across.
Coordinates are centred on CENTRE so map x/y look like real INTERACTION values.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math
from xml.sax.saxutils import quoteattr

import numpy as np

CENTRE = (1000.0, 1000.0)
FAMILIES = ("roundabout", "intersection", "merge")
FAMILY_NAMES = {"roundabout": "Roundabout", "intersection": "Intersection", "merge": "Merging"}


@dataclass
class PlainNetwork:
    nodes: list[dict] = field(default_factory=list)
    edges: list[dict] = field(default_factory=list)
    roundabout: list[str] | None = None     # ring node ids, counter-clockwise
    routes: list[tuple[str, str]] = field(default_factory=list)
    demand_veh_per_h: dict[str, float] = field(default_factory=dict)  # per entry edge
    # explicit lane links
    connections: list[tuple[str, int, str, int]] = field(default_factory=list)
    netconvert_options: list[str] = field(default_factory=list)
    min_headway_s: dict[str, float] = field(default_factory=dict)  # per entry edge, default 1.2 s
    description: str = ""

    def node(self, node_id: str, x: float, y: float, **attrs) -> None:
        self.nodes.append({"id": node_id, "x": f"{x + CENTRE[0]:.3f}", "y": f"{y + CENTRE[1]:.3f}",
                           **attrs})

    def edge(self, edge_id: str, start: str, end: str, lanes: int, speed: float, width: float,
             priority: int, shape=None, **attrs) -> None:
        entry = {"id": edge_id, "from": start, "to": end, "numLanes": str(lanes),
                 "speed": f"{speed:.2f}", "width": f"{width:.2f}", "priority": str(priority),
                 **attrs}
        if shape is not None:
            entry["shape"] = " ".join(f"{x + CENTRE[0]:.3f},{y + CENTRE[1]:.3f}" for x, y in shape)
        self.edges.append(entry)

    def write(self, nodes_path, edges_path, connections_path) -> None:
        def element(tag, attrs):
            pairs = " ".join(f"{k}={quoteattr(str(v))}" for k, v in attrs.items())
            return f"  <{tag} {pairs}/>\n"

        with open(nodes_path, "w") as handle:
            handle.write("<nodes>\n" + "".join(element("node", n) for n in self.nodes)
                         + "</nodes>\n")
        with open(edges_path, "w") as handle:
            handle.write("<edges>\n" + "".join(element("edge", e) for e in self.edges))
            if self.roundabout:
                ring_edges = [e["id"] for e in self.edges if e["id"].startswith("ring")]
                handle.write(element("roundabout", {"nodes": " ".join(self.roundabout),
                                                    "edges": " ".join(ring_edges)}))
            handle.write("</edges>\n")
        with open(connections_path, "w") as handle:
            handle.write("<connections>\n" + "".join(
                element("connection", {"from": a, "fromLane": i, "to": b, "toLane": j})
                for a, i, b, j in self.connections) + "</connections>\n")


def _arm_angles(rng: np.random.Generator, jitter_deg: float) -> np.ndarray:
    base = np.deg2rad([0.0, 90.0, 180.0, 270.0]) + rng.uniform(0, 2 * np.pi)
    return base + np.deg2rad(rng.uniform(-jitter_deg, jitter_deg, 4))


def roundabout(rng: np.random.Generator) -> PlainNetwork:
    """Single-lane four-arm roundabout; circulating traffic has right of way."""
    net = PlainNetwork()
    radius = rng.uniform(14.0, 22.0)
    width = rng.uniform(3.5, 4.5)
    arm_length = rng.uniform(55.0, 80.0)
    angles = np.sort(_arm_angles(rng, 18.0))
    ring_speed = rng.uniform(6.5, 8.0)
    arms = (np.rad2deg(angles) % 360).round(0).tolist()
    net.description = f"radius {radius:.1f} m, lane width {width:.2f} m, arms {arms} deg"
    ring = [f"r{i}" for i in range(4)]
    for i, a in enumerate(angles):
        net.node(ring[i], radius * math.cos(a), radius * math.sin(a), type="priority")
        net.node(f"a{i}", (radius + arm_length) * math.cos(a), (radius + arm_length) * math.sin(a),
                 type="dead_end")
    for i in range(4):
        a0, a1 = angles[i], angles[(i + 1) % 4]
        if a1 <= a0:
            a1 += 2 * np.pi
        arc = [(radius * math.cos(t), radius * math.sin(t)) for t in np.linspace(a0, a1, 16)]
        net.edge(f"ring{i}", ring[i], ring[(i + 1) % 4], 1, ring_speed, width, 3, shape=arc)
        speed = rng.uniform(11.0, 14.0)
        net.edge(f"in{i}", f"a{i}", ring[i], 1, speed, width - 0.3, 2)
        net.edge(f"out{i}", ring[i], f"a{i}", 1, speed, width - 0.3, 2)
        net.demand_veh_per_h[f"in{i}"] = rng.uniform(380.0, 620.0)
    net.roundabout = ring
    net.routes = [(f"in{i}", f"out{j}") for i in range(4) for j in range(4) if i != j]
    return net


def intersection(rng: np.random.Generator) -> PlainNetwork:
    """Unsignalized four-way intersection, all-way stop or priority, with every turn allowed."""
    net = PlainNetwork()
    kind = "allway_stop" if rng.uniform() < 0.5 else "priority"
    width = rng.uniform(3.2, 3.8)
    angles = _arm_angles(rng, 14.0)
    lengths = rng.uniform(60.0, 90.0, 4)
    arms = (np.rad2deg(angles) % 360).round(0).tolist()
    net.description = f"{kind}, lane width {width:.2f} m, arms {arms} deg"
    net.node("c", 0.0, 0.0, type=kind)
    for i, (a, length) in enumerate(zip(angles, lengths)):
        net.node(f"a{i}", length * math.cos(a), length * math.sin(a), type="dead_end")
        major = i % 2 == 0
        speed = rng.uniform(12.0, 15.0) if major else rng.uniform(10.0, 13.0)
        priority = 3 if major else 2
        net.edge(f"in{i}", f"a{i}", "c", 1, speed, width, priority)
        net.edge(f"out{i}", "c", f"a{i}", 1, speed, width, priority)
        low, high = (300.0, 480.0) if major else (180.0, 320.0)
        net.demand_veh_per_h[f"in{i}"] = rng.uniform(low, high)
    net.routes = [(f"in{i}", f"out{j}") for i in range(4) for j in range(4) if i != j]
    return net


def merge(rng: np.random.Generator) -> PlainNetwork:
    """Two-lane highway with an on-ramp joining a merge lane that ends."""
    net = PlainNetwork()
    width = rng.uniform(3.4, 3.8)
    merge_length = rng.uniform(50.0, 90.0)
    ramp_angle = np.deg2rad(rng.uniform(8.0, 16.0))
    speed = rng.uniform(11.0, 15.0)  # congested like the real merging scenes
    heading = rng.uniform(0, 2 * np.pi)
    c, s = math.cos(heading), math.sin(heading)
    rot = lambda x, y: (c * x - s * y, s * x + c * y)  # noqa: E731
    net.description = (f"merge lane {merge_length:.0f} m, "
                       f"ramp angle {np.rad2deg(ramp_angle):.0f} deg, lane width {width:.2f} m")
    net.node("h0", *rot(-110.0, 0.0), type="dead_end")
    net.node("m1", *rot(0.0, 0.0), type="priority")
    net.node("m2", *rot(merge_length, 0.0), type="priority")
    net.node("h3", *rot(merge_length + 80.0, 0.0), type="dead_end")
    ramp_length = 90.0
    start = (-ramp_length * math.cos(ramp_angle),
             -ramp_length * math.sin(ramp_angle) - 1.5 * width)
    net.node("r0", *rot(*start), type="dead_end")
    net.edge("hw_in", "h0", "m1", 2, speed, width, 4)
    net.edge("hw_merge", "m1", "m2", 3, speed, width, 4)
    net.edge("hw_out", "m2", "h3", 2, speed, width, 4)
    # a cubic Bezier curve whose last 30 m run beside the highway (no kink to steer through)
    p0, p3 = np.array(start), np.array([0.0, -width])
    p1 = p0 + 0.3 * (np.array([-40.0, -width]) - p0)
    p2 = np.array([-40.0, -width])
    t = np.linspace(0.0, 1.0, 16)[:, None]
    curve = (1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * p1 + 3 * (1 - t) * t ** 2 * p2 + t ** 3 * p3
    bend = [rot(*p) for p in curve]
    net.netconvert_options = ["--default.junctions.radius", "4"]
    net.edge("ramp", "r0", "m1", 1, speed * 0.75, width, 1, shape=bend)
    # ramp -> merge lane (0); highway lanes shift left; the merge lane ends at m2
    net.connections = [("ramp", 0, "hw_merge", 0), ("hw_in", 0, "hw_merge", 1),
                       ("hw_in", 1, "hw_merge", 2), ("hw_merge", 1, "hw_out", 0),
                       ("hw_merge", 2, "hw_out", 1)]
    net.routes = [("hw_in", "hw_out"), ("ramp", "hw_out")]
    net.demand_veh_per_h = {"hw_in": rng.uniform(2200.0, 2800.0),
                            "ramp": rng.uniform(500.0, 700.0)}
    net.min_headway_s = {"hw_in": 0.7}  # two lanes: two cars may enter close together
    return net


BUILDERS = {"roundabout": roundabout, "intersection": intersection, "merge": merge}
