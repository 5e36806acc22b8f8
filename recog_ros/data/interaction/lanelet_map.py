"""
Lanelet2 OSM maps as INTERACTION ships them, read into typed polylines.

Nodes carry ``lat``/``lon`` near (0, 0) (projected as :mod:`.projection` says); nodes with
``local_x``/``local_y`` tags use those directly. Ways keep their ``type``/``subtype`` tags;
``type=lanelet`` relations keep their left/right boundary ways. The writer emits the same
encoding, so one reader serves real and generated maps.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
import xml.etree.ElementTree as ET

import numpy as np

from .projection import latlon_to_xy, xy_to_latlon
from ...common.errors import MapFileError


@dataclass
class MapWay:
    id: int
    type: str
    subtype: str
    points: np.ndarray  # (K, 2) map-frame metres


@dataclass
class Lanelet:
    id: int
    left: int    # way id
    right: int   # way id
    subtype: str = "road"
    regulatory_elements: list[int] = field(default_factory=list)


@dataclass
class LaneletMap:
    source: str
    ways: list[MapWay]
    lanelets: list[Lanelet] = field(default_factory=list)
    regulatory_elements: dict[int, dict[str, str]] = field(default_factory=dict)

    def bounds(self) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) over all way points."""
        points = np.concatenate([w.points for w in self.ways]) if self.ways else np.zeros((1, 2))
        return (float(points[:, 0].min()), float(points[:, 1].min()),
                float(points[:, 0].max()), float(points[:, 1].max()))


def _tags(element: ET.Element) -> dict[str, str]:
    return {tag.get("k"): tag.get("v") for tag in element.findall("tag")}


def read_lanelet_map(path: str | Path) -> LaneletMap:
    """Parse an OSM file; raises MapFileError naming the file, line and element at fault."""
    path = Path(path)
    if not path.is_file():
        raise MapFileError(path, "map file not found")
    try:
        tree_root = ET.parse(path).getroot()
    except ET.ParseError as error:
        line = error.position[0] if error.position else None
        raise MapFileError(path, f"not well-formed XML: {error}", line=line) from None
    if tree_root.tag != "osm":
        raise MapFileError(path, f"root element is <{tree_root.tag}>, expected <osm>")

    node_ids, lats, lons, local = [], [], [], {}
    for node in tree_root.iter("node"):
        try:
            node_id = int(node.get("id"))
            tags = _tags(node)
            if "local_x" in tags and "local_y" in tags:
                local[node_id] = (float(tags["local_x"]), float(tags["local_y"]))
                lat = lon = 0.0
            else:
                lat, lon = float(node.get("lat")), float(node.get("lon"))
        except (TypeError, ValueError):
            raise MapFileError(path, "node needs an integer id and numeric lat/lon (or local_x/"
                               "local_y tags)", column="node", value=dict(node.attrib)) from None
        if not (np.isfinite(lat) and np.isfinite(lon)):
            raise MapFileError(path, "node has a non-finite coordinate", column="node",
                               value=dict(node.attrib))
        node_ids.append(node_id)
        lats.append(lat)
        lons.append(lon)
    xs, ys = latlon_to_xy(np.asarray(lats), np.asarray(lons)) if node_ids else ([], [])
    coordinates = {nid: (float(x), float(y)) for nid, x, y in zip(node_ids, np.atleast_1d(xs),
                                                                  np.atleast_1d(ys))}
    coordinates.update(local)

    ways = []
    for way in tree_root.iter("way"):
        try:
            way_id = int(way.get("id"))
        except (TypeError, ValueError):
            raise MapFileError(path, "way without an integer id", column="way",
                               value=way.get("id")) from None
        refs = []
        for nd in way.findall("nd"):
            try:
                refs.append(coordinates[int(nd.get("ref"))])
            except (KeyError, TypeError, ValueError):
                raise MapFileError(path, f"way {way_id} refers to an unknown node", column="nd",
                                   value=nd.get("ref")) from None
        tags = _tags(way)
        if len(refs) < 2:
            continue  # a degenerate way draws nothing; real maps contain a few
        ways.append(MapWay(way_id, tags.get("type", ""), tags.get("subtype", ""),
                           np.asarray(refs, dtype=np.float64)))

    lanelets, regulatory = [], {}
    way_ids = {w.id for w in ways}
    for relation in tree_root.iter("relation"):
        tags = _tags(relation)
        relation_id = int(relation.get("id"))
        if tags.get("type") == "regulatory_element":
            regulatory[relation_id] = tags
        if tags.get("type") != "lanelet":
            continue
        members = {m.get("role"): int(m.get("ref")) for m in relation.findall("member")
                   if m.get("type") == "way"}
        for role in ("left", "right"):
            if members.get(role) not in way_ids:
                raise MapFileError(path, f"lanelet {relation_id} has no valid '{role}' way",
                                   column="relation", value=members.get(role))
        rules = [int(m.get("ref")) for m in relation.findall("member")
                 if m.get("role") == "regulatory_element"]
        lanelets.append(Lanelet(relation_id, members["left"], members["right"],
                                tags.get("subtype", "road"), rules))
    return LaneletMap(str(path), ways, lanelets, regulatory)


def write_lanelet_map(lanelet_map: LaneletMap, path: str | Path) -> None:
    """Write a map in the INTERACTION encoding: lat/lon nodes near (0, 0), typed ways, lanelets."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    root = ET.Element("osm", version="0.6", generator="recog_ros")
    next_node = 1
    way_nodes: dict[int, list[int]] = {}
    for way in lanelet_map.ways:
        lat, lon = xy_to_latlon(way.points[:, 0], way.points[:, 1])
        ids = []
        for la, lo in zip(np.atleast_1d(lat), np.atleast_1d(lon)):
            ET.SubElement(root, "node", id=str(next_node), visible="true", version="1",
                          lat=f"{la:.11f}", lon=f"{lo:.11f}")
            ids.append(next_node)
            next_node += 1
        way_nodes[way.id] = ids
    for way in lanelet_map.ways:
        element = ET.SubElement(root, "way", id=str(way.id), visible="true", version="1")
        for node_id in way_nodes[way.id]:
            ET.SubElement(element, "nd", ref=str(node_id))
        ET.SubElement(element, "tag", k="type", v=way.type)
        if way.subtype:
            ET.SubElement(element, "tag", k="subtype", v=way.subtype)
    for rule_id, tags in lanelet_map.regulatory_elements.items():
        element = ET.SubElement(root, "relation", id=str(rule_id), visible="true", version="1")
        for k, v in tags.items():
            if k == "ref_line":  # the stop line(s) this rule refers to, as way ids
                for ref in v.split(","):
                    ET.SubElement(element, "member", type="way", ref=ref, role="ref_line")
            else:
                ET.SubElement(element, "tag", k=k, v=v)
    for lanelet in lanelet_map.lanelets:
        element = ET.SubElement(root, "relation", id=str(lanelet.id), visible="true", version="1")
        ET.SubElement(element, "member", type="way", ref=str(lanelet.left), role="left")
        ET.SubElement(element, "member", type="way", ref=str(lanelet.right), role="right")
        for rule in lanelet.regulatory_elements:
            ET.SubElement(element, "member", type="relation", ref=str(rule),
                          role="regulatory_element")
        for k, v in (("type", "lanelet"), ("subtype", lanelet.subtype), ("location", "urban"),
                     ("one_way", "yes"), ("region", "de")):
            ET.SubElement(element, "tag", k=k, v=v)
    ET.indent(root)
    ET.ElementTree(root).write(path, encoding="UTF-8", xml_declaration=True)
