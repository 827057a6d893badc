"""Recording the graph from perception events (the paper's observer and prediction
modules).

Each event: the robot's place is the nearest one, or a new place when the robot is
more than 2 m from every place, joined to the previous one by the behavior that got
it there (goTo, both ways). The place keeps the latest local grid and the objects
seen; the global map merges every grid; frontiers are sampled where free space meets
the unknown and pruned once that area is known; then the affordance rules bring the
place's edges up to date.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from sgraph_link import affordances
from sgraph_link.graph import FRONTIER, OBJECT, PLACE, SituationalGraph
from sgraph_link.grid import Grid, frontiers, near_mask, reachable
from teleop_hardware.robot import PerceptionEvent

NEW_PLACE_DISTANCE = 2.0
#: How far an object's status has gone (new, asked about, answered): a report from
#: another robot only ever takes it further.
STATUS_RANK = {"new": 0, "requested": 1, "handled": 2, "declined": 2}
REPORTED_REACH = 3.0  # m from this robot's nearest place to an object another robot found


@dataclass
class RecorderSettings:
    """When the graph gets a new place and how frontiers are sampled."""

    new_place_distance: float = NEW_PLACE_DISTANCE
    grid_capture_distance: float = 1.0  # a place keeps grids taken this close to it
    frontier_spacing: float = 1.5  # no two frontiers closer
    frontier_place_distance: float = 0.8  # a frontier this near a place has been visited
    frontier_known_radius: float = 0.6  # a frontier is explored once this disc is known ...
    frontier_known_fraction: float = 0.97  # ... to this fraction
    frontier_min_cells: int = 5
    frontier_clearance: float = 0.35  # m from anything occupied (the robot's half width and margin)
    robot_radius: float = 0.3  # a frontier must be reachable for a robot this wide ...
    frontier_reach_slack: float = 0.6  # ... to within this distance
    map_size: tuple = (24.0, 19.0)
    map_origin: tuple = (-2.0, -2.0)
    resolution: float = 0.1


@dataclass
class RecordResult:
    """What one perception event changed in the graph."""

    place: str
    new_place: str | None = None
    new_objects: list = field(default_factory=list)
    new_frontiers: list = field(default_factory=list)
    pruned_frontiers: list = field(default_factory=list)


class GraphRecorder:
    """Turns perception events into places, objects, frontiers and the merged map."""

    def __init__(self, graph: SituationalGraph | None = None, rules=None, settings: RecorderSettings | None = None):
        self.graph = graph or SituationalGraph()
        self.rules = rules if rules is not None else affordances.load()
        self.s = settings or RecorderSettings()
        self.map = Grid.empty(*self.s.map_origin, *self.s.map_size, self.s.resolution)
        self.current: str | None = None
        self.events = 0

    def record(self, ev: PerceptionEvent, link_ok: bool = True, behavior: str = "goTo") -> RecordResult:
        sg, s = self.graph, self.s
        x, y, yaw = (float(v) for v in ev.pose)
        grid = Grid(ev.grid.x0, ev.grid.y0, ev.grid.resolution, ev.grid.cells.copy())
        self.map.merge(grid)
        nearest, dist = sg.nearest_place(x, y)
        result = RecordResult(place=nearest)
        if nearest is None or dist > s.new_place_distance:
            place = sg.add_place(x, y, yaw, grid=grid, time=ev.time, link_ok=link_ok)
            previous = self.current if self.current in sg.g else nearest
            if previous is not None:
                px, py = sg.xy(previous)
                d = math.hypot(px - x, py - y)
                sg.add_behavior(previous, place, behavior, d)
                sg.add_behavior(place, previous, "goTo", d)
            result.new_place = place
        else:
            place = nearest
            node = sg.node(place)
            if dist <= s.grid_capture_distance:
                node["grid"] = grid
                node["time"] = float(ev.time)
            if link_ok:
                node["link_ok"] = True
        self.current = result.place = place
        for obj in ev.objects:
            known = obj.id in sg.g
            sg.add_object(obj.id, obj.label, obj.position, obj.extra, seen_from=place, time=ev.time)
            if not known:
                result.new_objects.append(obj.id)
        self._update_frontiers(place, grid, result)
        for p in {place, *(sg.node(o)["seen_from"][0] for o in result.new_objects)}:
            affordances.apply(sg, p, self.rules)
        self.events += 1
        return result

    def refresh(self, place: str | None = None) -> None:
        """Re-evaluate the rules after something changed outside perception (a door opened,
        a hazard handled)."""
        places = [place] if place else self.graph.nodes(PLACE)
        for p in places:
            affordances.apply(self.graph, p, self.rules)

    def _update_frontiers(self, place: str, local: Grid, result: RecordResult) -> None:
        sg, s = self.graph, self.s
        # Prune, where this grid changed the map: frontiers whose surroundings are now
        # known, or that a place now covers.
        lx, ly = local.x0 + local.shape[1] * local.resolution / 2, local.y0 + local.shape[0] * local.resolution / 2
        half = max(local.shape) * local.resolution / 2 * math.sqrt(2)
        for f, _ in sg.near(lx, ly, half + s.frontier_known_radius, FRONTIER):
            fx, fy = sg.xy(f)
            if (
                sg.near(fx, fy, s.frontier_place_distance, PLACE)
                or self.map.known_fraction(fx, fy, s.frontier_known_radius) >= s.frontier_known_fraction
            ):
                sg.remove(f)
                result.pruned_frontiers.append(f)
        # Sample new ones from the global map around this grid (what is still unknown).
        window = self._window(local)
        px, py = sg.xy(place)
        reach = None
        for fr in frontiers(window, s.frontier_clearance, s.frontier_min_cells):
            if self.map.known_fraction(fr.x, fr.y, s.frontier_known_radius) >= s.frontier_known_fraction:
                continue
            if sg.near(fr.x, fr.y, s.frontier_spacing, FRONTIER) or sg.near(
                fr.x, fr.y, s.frontier_place_distance, PLACE
            ):
                continue
            if reach is None:  # only a frontier the robot can drive to through known free space
                reach = reachable(window, (px, py), s.robot_radius)
            if not near_mask(reach, window, fr.x, fr.y, s.frontier_reach_slack):
                continue
            result.new_frontiers.append(sg.add_frontier(fr.x, fr.y, fr.size, fr.width, source=place))

    def _window(self, local: Grid) -> Grid:
        """The global map cropped to the local grid's extent."""
        r0, c0 = self.map.index(local.x0 + 1e-6, local.y0 + 1e-6)
        h, w = local.shape
        r0, c0 = max(0, int(r0)), max(0, int(c0))
        cells = self.map.cells[r0 : r0 + h, c0 : c0 + w].copy()
        x0, y0 = self.map.x0 + c0 * self.map.resolution, self.map.y0 + r0 * self.map.resolution
        return Grid(x0, y0, self.map.resolution, cells)

    def add_reported(self, reported: list[dict]) -> list[str]:
        """Objects another robot found ({id, label, x, y, z, status, by}), in this robot's
        frame: one not yet seen here hangs from the nearest place within `REPORTED_REACH`
        (none: it waits for a report once this robot's graph reaches it, as its map does,
        so that the approach is planned on what this robot knows), and a status another
        robot took further (a person declined, a bottle handled) is taken here too, so this
        robot does not ask again. The rules are applied again where anything changed;
        returns the objects added."""
        sg, added, places = self.graph, [], set()
        for o in reported:
            oid, status = str(o["id"]), o.get("status") or "new"
            if oid in sg.g:
                node = sg.node(oid)
                if node["kind"] == OBJECT and STATUS_RANK.get(status, 0) > STATUS_RANK.get(node.get("status"), 0):
                    node["status"] = status
                    places.update(node["seen_from"][:1])
                continue
            place, dist = sg.nearest_place(float(o["x"]), float(o["y"]))
            if place is None or dist > REPORTED_REACH:
                continue
            position = (float(o["x"]), float(o["y"]), float(o.get("z", 0.0)))
            sg.add_object(oid, str(o["label"]), position, {"reported_by": list(o.get("by", ()))}, seen_from=place)
            sg.node(oid)["status"] = status
            added.append(oid)
            places.add(place)
        for p in places:
            affordances.apply(sg, p, self.rules)
        return added

    def objects(self, label: str | None = None) -> list[str]:
        return [o for o in self.graph.nodes(OBJECT) if label is None or self.graph.node(o)["label"] == label]
