"""
SUMO plain-XML road networks for the three INTERACTION families, with seeded geometry.

Each builder returns a :class:`PlainNetwork` (nodes, edges, optional roundabout) and the routes
(from edge, to edge) that traffic may take. Sizes follow the real scenes: 100-200 m across.
Coordinates are centred on CENTRE so map x/y look like real INTERACTION values.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
import math
from xml.sax.saxutils import quoteattr

import numpy as np

CENTRE = (1000.0, 1000.0)
FAMILIES = ("roundabout", "intersection", "merge")
FAMILY_NAMES = {"roundabout": "Roundabout", "intersection": "Intersection", "merge": "Merging"}


@dataclass(frozen=True)
class DriverRanges:
    """Uniform ranges (low, high) the drivers' parameters are drawn from, per family."""

    car_follow_model: str = "IDM"
    sigma: tuple[float, float] = (0.05, 0.3)  # Krauss driver imperfection (IDM ignores it)
    accel_mps2: tuple[float, float] = (1.0, 2.2)
    decel_mps2: tuple[float, float] = (1.8, 3.2)
    tau_s: tuple[float, float] = (0.9, 1.8)
    min_gap_m: tuple[float, float] = (1.2, 3.0)
    timegap_minor_s: tuple[float, float] = (0.8, 2.0)
    stop_sign_wait_s: tuple[float, float] = (0.8, 2.5)
    rolling_stop_share: float = 0.5  # drivers who barely halt at a stop sign (wait 0-0.2 s)
    impatience: tuple[float, float] = (0.0, 0.6)
    speed_factor_sd: float = 0.1
    speed_factor_mean: float = 1.0  # drivers' speed against the limit; the calibration may turn it

    def assertive(self, level: float) -> "DriverRanges":
        """
        Make these drivers more (level > 1) or less (< 1) assertive at junctions.

        Shorter accepted gaps and stop-sign waits by the factor, impatience shifted with it: the
        knob the calibration against real recordings turns besides demand.
        """
        if level == 1.0:
            return self
        shift = 0.5 * (level - 1.0)
        return replace(self,
                       timegap_minor_s=tuple(v / level for v in self.timegap_minor_s),
                       stop_sign_wait_s=tuple(v / level for v in self.stop_sign_wait_s),
                       impatience=tuple(float(np.clip(v + shift, 0.0, 1.0))
                                        for v in self.impatience))

    @property
    def description(self) -> str:
        return (f"{self.car_follow_model}, speed factor {self.speed_factor_mean:.2f}, "
                f"accepted gap {self.timegap_minor_s[0]:.2f}-"
                f"{self.timegap_minor_s[1]:.2f} s, stop-sign wait {self.stop_sign_wait_s[0]:.1f}-"
                f"{self.stop_sign_wait_s[1]:.1f} s, impatience {self.impatience[0]:.2f}-"
                f"{self.impatience[1]:.2f}")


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
    drivers: DriverRanges = field(default_factory=DriverRanges)
    crossings: list[str] = field(default_factory=list)  # edges with a pedestrian crossing
    double_centre_line: bool = False  # solid_solid between opposite directions
    # what the demand is calibrated to: ("stopped_share" | "neighbours", low, high); one target
    # is drawn per scene from [low, high]; None keeps the demand as drawn
    calibration: tuple[str, float, float] | None = None
    # parked cars: (entry edge, where along it as a fraction of its length), one car each
    parking: list[tuple[str, float]] = field(default_factory=list)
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


def _arm_angles(rng: np.random.Generator, count: int, jitter_deg: float) -> np.ndarray:
    base = np.deg2rad(np.arange(count) * 360.0 / count) + rng.uniform(0, 2 * np.pi)
    return np.sort(base + np.deg2rad(rng.uniform(-jitter_deg, jitter_deg, count)))


# parked cars per scene, drawn uniformly from (low, high): real recordings track the cars parked at
# the kerb within the drone's view, standing for minutes (docs/scenes.md)
PARKED_CARS = {"roundabout": (0, 1), "intersection": (0, 2)}


def _parking(rng: np.random.Generator, arms: int, count: tuple[int, int]):
    """Kerb spots for parked cars on distinct approaches, 20-60 % along each."""
    n = int(rng.integers(count[0], count[1] + 1))
    chosen = rng.choice(arms, size=min(n, arms), replace=False)
    return [(f"in{int(i)}", float(rng.uniform(0.2, 0.6))) for i in chosen]


def roundabout(rng: np.random.Generator) -> PlainNetwork:
    """
    Three to five arm roundabout, one or two circulating lanes; circulating traffic has priority.

    Ranges follow the real INTERACTION roundabouts: ring radius 12-30 m, 3.5-5.5 m/s on the ring,
    approaches at urban speeds; the demand is calibrated so that entries queue and yield.
    """
    net = PlainNetwork()
    arms = int(rng.choice([3, 4, 4, 4, 5]))
    lanes = 2 if rng.uniform() < 0.35 else 1
    radius = rng.uniform(12.0, 20.0) if lanes == 1 else rng.uniform(18.0, 30.0)
    width = rng.uniform(3.3, 4.2)
    arm_length = rng.uniform(40.0, 60.0)
    angles = _arm_angles(rng, arms, 60.0 / arms)
    ring_speed = rng.uniform(3.5, 5.5)
    approach_speed = rng.uniform(6.0, 8.5)
    degrees = (np.rad2deg(angles) % 360).round(0).tolist()
    net.description = (f"radius {radius:.1f} m, {lanes} lane(s), lane width {width:.2f} m, "
                       f"ring {ring_speed:.1f} m/s, arms {degrees} deg")
    ring = [f"r{i}" for i in range(arms)]
    per_lane = 1.0 if lanes == 1 else 0.8  # two-lane rings serve less per lane in SUMO
    for i, a in enumerate(angles):
        net.node(ring[i], radius * math.cos(a), radius * math.sin(a), type="priority")
        net.node(f"a{i}", (radius + arm_length) * math.cos(a), (radius + arm_length) * math.sin(a),
                 type="dead_end")
    for i in range(arms):
        a0, a1 = angles[i], angles[(i + 1) % arms]
        if a1 <= a0:
            a1 += 2 * np.pi
        arc = [(radius * math.cos(t), radius * math.sin(t)) for t in np.linspace(a0, a1, 16)]
        net.edge(f"ring{i}", ring[i], ring[(i + 1) % arms], lanes, ring_speed, width, 3, shape=arc)
        speed = approach_speed * rng.uniform(0.9, 1.1)
        net.edge(f"in{i}", f"a{i}", ring[i], lanes, speed, width - 0.2, 2)
        net.edge(f"out{i}", ring[i], f"a{i}", lanes, speed, width - 0.2, 2)
        net.demand_veh_per_h[f"in{i}"] = rng.uniform(340.0, 480.0) * 4 / arms * per_lane
        if rng.uniform() < 0.9:
            net.crossings.append(f"in{i}")
    net.roundabout = ring
    net.routes = [(f"in{i}", f"out{j}") for i in range(arms) for j in range(arms) if i != j]
    net.drivers = DriverRanges(timegap_minor_s=(0.4, 1.1), impatience=(0.3, 1.0))
    net.calibration = ("stopped_share", 0.10, 0.18)
    net.double_centre_line = rng.uniform() < 0.4
    net.parking = _parking(rng, arms, PARKED_CARS["roundabout"])
    return net


def intersection(rng: np.random.Generator) -> PlainNetwork:
    """
    Unsignalized three or four arm intersection with an all-way stop.

    Like the real INTERACTION intersections: urban speeds, most drivers rolling through the stop,
    crossings at most arms, every turn allowed.
    """
    net = PlainNetwork()
    arms = 4 if rng.uniform() < 0.8 else 3
    kind = "allway_stop"
    width = rng.uniform(3.0, 3.8)
    angles = _arm_angles(rng, arms, 12.0)
    lengths = rng.uniform(35.0, 55.0, arms)
    degrees = (np.rad2deg(angles) % 360).round(0).tolist()
    net.description = f"{kind}, lane width {width:.2f} m, arms {degrees} deg"
    net.node("c", 0.0, 0.0, type=kind)
    major_speed = rng.uniform(7.5, 9.5)
    major_lanes = 2 if rng.uniform() < 0.25 else 1
    for i, (a, length) in enumerate(zip(angles, lengths)):
        net.node(f"a{i}", length * math.cos(a), length * math.sin(a), type="dead_end")
        major = i % 2 == 0
        speed = major_speed if major else major_speed * rng.uniform(0.7, 0.9)
        priority = 3 if major else 2
        lanes = major_lanes if major else 1
        net.edge(f"in{i}", f"a{i}", "c", lanes, speed, width, priority)
        net.edge(f"out{i}", "c", f"a{i}", lanes, speed, width, priority)
        low, high = (150.0, 220.0) if major else (160.0, 230.0)
        net.demand_veh_per_h[f"in{i}"] = rng.uniform(low, high) * 4 / arms * lanes
        if rng.uniform() < 0.95:
            net.crossings.append(f"in{i}")
    net.netconvert_options = ["--default.junctions.radius", f"{rng.uniform(5.0, 9.0):.1f}"]
    net.routes = [(f"in{i}", f"out{j}") for i in range(arms) for j in range(arms) if i != j]
    net.drivers = DriverRanges(car_follow_model="Krauss", timegap_minor_s=(0.5, 1.4),
                               impatience=(0.3, 1.0), rolling_stop_share=0.85,
                               stop_sign_wait_s=(4.0, 10.0))
    net.calibration = ("neighbours", 1.9, 2.8)
    net.double_centre_line = rng.uniform() < 0.5
    net.parking = _parking(rng, arms, PARKED_CARS["intersection"])
    return net


def merge(rng: np.random.Generator) -> PlainNetwork:
    """Two-lane highway with an on-ramp joining a merge lane that ends."""
    net = PlainNetwork()
    width = rng.uniform(3.4, 3.8)
    merge_length = rng.uniform(50.0, 90.0)
    ramp_angle = np.deg2rad(rng.uniform(8.0, 16.0))
    # from urban on-ramps (30 km/h) to congested highway (55 km/h), like the real merging scenes;
    # the low end also gives straight roads on which cars cruise at urban speeds
    speed = rng.uniform(8.0, 15.0)
    heading = rng.uniform(0, 2 * np.pi)
    c, s = math.cos(heading), math.sin(heading)
    rot = lambda x, y: (c * x - s * y, s * x + c * y)  # noqa: E731
    net.description = (f"merge lane {merge_length:.0f} m, limit {speed:.1f} m/s, "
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
