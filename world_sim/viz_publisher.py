"""world_sim's /viz topics for RViz and Foxglove: thin wiring of ``viz.VizState`` into ROS messages.

Latched (transient-local, depth 1), frame ``world``, stamped with the simulation time of the state:
  /viz/phi_lambda, /viz/field_<m>   nav_msgs/OccupancyGrid (values 0..100, ``runtime.viz_cell_m``)
  /viz/markers                      visualization_msgs/MarkerArray (robots, ids, links, Voronoi, windows)
A steady timer at ``runtime.viz_rate_hz`` publishes when the state or λ changed and a /viz topic has a
subscriber (a viewer, or the bag); the step path only stores the state, so the lockstep loop pays one
array copy per step and the drawing once per period, and nothing while nobody watches.
"""
from __future__ import annotations

import array

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point
from nav_msgs.msg import OccupancyGrid
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray
from coverage_interfaces.msg import DualWeights

from . import ros_common as rc
from .lockstep import stamp_of_step
from .viz import FRAME, Grid, MarkerSpec, VizState, markers

PHI_TOPIC, FIELD_TOPIC, MARKER_TOPIC = "/viz/phi_lambda", "/viz/field_{}", "/viz/markers"
KINDS = {"sphere_list": Marker.SPHERE_LIST, "line_list": Marker.LINE_LIST, "text": Marker.TEXT_VIEW_FACING}


def _color(rgba) -> ColorRGBA:
    return ColorRGBA(r=float(rgba[0]), g=float(rgba[1]), b=float(rgba[2]), a=float(rgba[3]))


class VizPublisher:
    def __init__(self, node, cfg, fields, rules, rejections, wire):
        self.node, self.cfg = node, cfg
        self.state = VizState(cfg, fields, rules, rejections)
        latched = rc.qos(1, latched=True)
        self.pub_phi = node.create_publisher(OccupancyGrid, PHI_TOPIC, latched)
        self.pub_fields = [node.create_publisher(OccupancyGrid, FIELD_TOPIC.format(k), latched)
                           for k in range(len(self.state.grids.fields))]
        self.pub_markers = node.create_publisher(MarkerArray, MARKER_TOPIC, latched)
        node.create_subscription(DualWeights, rc.DUAL, wire(self.state.on_weights),
                                 rc.input_qos(cfg.episode.num_steps // cfg.dual.period_steps + 2))
        node.create_timer(1.0 / cfg.runtime.viz_rate_hz, wire(self.publish), clock=rc.steady_clock())
        self._fields_sent = False

    def on_state(self, s) -> None:
        self.state.on_state(s.step, s.positions_m, s.live)

    def _grid(self, g: Grid, stamp) -> OccupancyGrid:
        msg = OccupancyGrid()
        msg.header.stamp, msg.header.frame_id = stamp, FRAME
        msg.info.resolution, msg.info.width, msg.info.height = float(g.cell_m), g.width, g.height
        msg.info.origin.orientation.w = 1.0
        msg.data = array.array("b", g.data)
        return msg

    def _marker(self, m: MarkerSpec, stamp) -> Marker:
        msg = Marker(ns=m.ns, id=m.id, type=KINDS[m.kind], action=Marker.ADD, text=m.text)
        msg.header.stamp, msg.header.frame_id = stamp, FRAME
        msg.pose.orientation.w = 1.0
        msg.scale.x = msg.scale.y = msg.scale.z = float(m.scale_m)
        msg.color = _color(m.rgba)
        if m.kind == "text":
            msg.pose.position.x, msg.pose.position.y = (float(v) for v in m.points_m[0])
        else:
            msg.points = [Point(x=float(x), y=float(y)) for x, y in m.points_m]
            msg.colors = [_color(c) for c in m.colors]
        return msg

    def watched(self) -> bool:
        """Whether any /viz topic has a subscriber.  While none has, nothing is built (at 32 robots the
        markers and Voronoi outlines were half of world_sim's main-thread CPU) and the state stays due,
        so a viewer that starts later gets the latest picture at the next tick."""
        return any(p.get_subscription_count() for p in (self.pub_markers, self.pub_phi, *self.pub_fields))

    def publish(self) -> list:
        st = self.state
        if not self.watched() or not st.due():
            return []
        sec, nanosec = stamp_of_step(st.step, self.cfg.dynamics.dt_s)
        stamp = Time(sec=sec, nanosec=nanosec)
        if not self._fields_sent:               # static: once, latched
            for pub, g in zip(self.pub_fields, st.grids.fields):
                pub.publish(self._grid(g, stamp))
            self._fields_sent = True
        w = st.field_weights()
        if w is not None:
            self.pub_phi.publish(self._grid(st.grids.phi_lambda(w), stamp))
        self.pub_markers.publish(MarkerArray(markers=[self._marker(m, stamp)
                                                      for m in markers(self.cfg, st.positions_m, st.live)]))
        return []
