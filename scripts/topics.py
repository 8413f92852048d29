"""Inspect ROS 2 topics over rclpy's graph API (the PyPI wheels ship no ``ros2`` CLI).

    python scripts/topics.py list                               # every topic with its type
    python scripts/topics.py info /coverage/dual_weights -v     # endpoints with node names and QoS
    python scripts/topics.py echo /coverage/dual_weights --once --field lambdas
    python scripts/topics.py echo /robot_3/gnn coverage_interfaces/msg/GnnPacket --count 5
    python scripts/topics.py hz /coverage/costs --duration-s 5

Environment: ``scripts.ros_env.ros_environment()`` is applied before rclpy.init (loopback Fast DDS
profile, ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST).  ROS_DOMAIN_ID comes from the environment; set it
to the swarm's domain.  Without it a free (hence empty) domain is claimed, and a note says so.

echo matches the publishers' QoS: reliable unless a publisher is best-effort, transient-local when
every publisher offers it (so latched topics such as /world/info deliver their last message).
Errors (unknown topic, unimportable type, bad field path, no message) exit with 1 and one line on
stderr naming the value.
"""
from __future__ import annotations

import argparse
import contextlib
import importlib
import math
import os
import re
import statistics
import sys
import time

from scripts.ros_env import ros_environment

ARRAY_MAX = 16          # longer arrays are truncated unless --full
ARRAY_HEAD = 4          # items shown of a truncated array
POLL_S = 0.1            # graph polling period while waiting for discovery
# Discovery of a running process took 0.1-3 s here (bounded by Fast DDS's 3 s participant announcement
# period), so list/info wait 4 s; echo/hz stop waiting as soon as a publisher shows up.
WAIT_S = 4.0
# A transient-local publisher sends its whole history on subscription, oldest first: --once prints the
# newest of that burst, the last message before a LATCH_GAP_S gap (at most LATCH_CAP_S after the first).
LATCH_GAP_S = 0.15
LATCH_CAP_S = 1.0


class ToolError(Exception):
    """An error for the user: printed as one line, exit code 1."""


# ---------------------------------------------------------------- message types and fields

def _split_type(type_str: str) -> tuple[str, str]:
    """'pkg/msg/Type' or 'pkg/Type' -> (pkg, Type)."""
    parts = type_str.strip().split("/")
    if len(parts) == 2 and all(parts):
        return parts[0], parts[1]
    if len(parts) == 3 and parts[1] == "msg" and parts[0] and parts[2]:
        return parts[0], parts[2]
    raise ToolError(f"bad message type {type_str!r}: expected pkg/msg/Type, e.g. geometry_msgs/msg/PoseStamped")


def canonical_type(type_str: str) -> str:
    pkg, name = _split_type(type_str)
    return f"{pkg}/msg/{name}"


def get_message(type_str: str):
    """The message class of a type string (rosidl_runtime_py when installed, else importlib)."""
    pkg, name = _split_type(type_str)
    try:
        from rosidl_runtime_py.utilities import get_message as _rosidl_get
    except ImportError:
        _rosidl_get = None
    if _rosidl_get is not None:
        try:
            return _rosidl_get(f"{pkg}/msg/{name}")
        except (AttributeError, ModuleNotFoundError, ValueError) as exc:
            raise ToolError(f"unknown message type {type_str!r}: {exc}") from exc
    try:
        module = importlib.import_module(f"{pkg}.msg")
    except ImportError as exc:
        raise ToolError(f"unknown message type {type_str!r}: cannot import {pkg}.msg ({exc}); "
                        f"is the interface package built into this venv?") from exc
    cls = getattr(module, name, None)
    if cls is None or not hasattr(cls, "get_fields_and_field_types"):
        raise ToolError(f"unknown message type {type_str!r}: {pkg}.msg has no message {name}")
    return cls


_SEQ = re.compile(r"^sequence<([^,>]+)(?:,\s*\d+)?>$")
_ARR = re.compile(r"^(.+)\[\d*\]$")


def element_type(field_type: str) -> str | None:
    """'sequence<double>', 'sequence<double, 5>', 'double[3]' -> 'double'; None for a non-array."""
    m = _SEQ.match(field_type) or _ARR.match(field_type)
    return m.group(1).strip() if m else None


def _is_message_type(t: str) -> bool:
    return "/" in t


def field_type_of(msg_cls, path: str) -> str:
    """Type string of the field at dotted ``path`` (integers index arrays); ToolError if it does not exist."""
    t = canonical_type(msg_cls.__module__.split(".")[0] + "/" + msg_cls.__name__)
    for part in path.split("."):
        elem = element_type(t)
        if elem is not None:
            if not part.isdigit():
                raise ToolError(f"bad field path {path!r}: {part!r} indexes an array ({t}); use an integer")
            t = elem
            continue
        if not _is_message_type(t):
            raise ToolError(f"bad field path {path!r}: {part!r} is below a {t}, which has no fields")
        fields = get_message(t).get_fields_and_field_types()
        if part not in fields:
            raise ToolError(f"bad field path {path!r}: {canonical_type(t)} has no field {part!r} "
                            f"(fields: {', '.join(fields)})")
        t = fields[part]
    return t


def get_field(msg, path: str):
    value = msg
    for part in path.split("."):
        if part.isdigit():
            if int(part) >= len(value):
                raise ToolError(f"bad field path {path!r}: index {part} of an array of {len(value)} items")
            value = value[int(part)]
        else:
            value = getattr(value, part)
    return value


# ---------------------------------------------------------------- YAML-ish formatting

def _scalar(value, t: str) -> str:
    if t == "boolean":
        return "true" if value else "false"
    if t == "float":            # float32: shortest text that round-trips the float32, not the double
        import numpy as np
        return str(np.float32(value))
    if t == "double":
        return repr(float(value))
    if t.startswith("string") or t.startswith("wstring"):
        s = str(value)
        return repr(s) if (s == "" or s != s.strip() or ": " in s or s[:1] in "[{-#'\"") else s
    if isinstance(value, bytes):  # byte/octet fields come as 1-byte bytes
        return str(value[0])
    return str(value) if isinstance(value, str) else str(int(value))


def _flow(items: list, elem: str, full: bool) -> str:
    if not full and len(items) > ARRAY_MAX:
        head = ", ".join(_scalar(v, elem) for v in items[:ARRAY_HEAD])
        return f"[{head}, ... ({len(items)} items)]"
    return "[" + ", ".join(_scalar(v, elem) for v in items) + "]"


def _message_lines(msg, indent: int, full: bool) -> list[str]:
    lines = []
    for name, t in msg.get_fields_and_field_types().items():
        lines += _field_lines(name, getattr(msg, name), t, indent, full)
    return lines


def _block(value, t: str, indent: int, full: bool) -> list[str] | str:
    """A value as YAML: a one-line string (scalar, flow list) or a list of lines (message, list of messages)."""
    pad = "  " * indent
    elem = element_type(t)
    if elem is not None:
        items = list(value)
        if not _is_message_type(elem) or not items:
            return _flow(items, elem, full)
        shown = items if full or len(items) <= ARRAY_MAX else items[:ARRAY_HEAD]
        lines = []
        for item in shown:
            sub = _message_lines(item, 0, full)
            lines += [pad + "- " + sub[0]] + [pad + "  " + s for s in sub[1:]]
        if len(shown) < len(items):
            lines.append(pad + f"- ... ({len(items)} items)")
        return lines
    if _is_message_type(t):
        return _message_lines(value, indent, full)
    return _scalar(value, t)


def _field_lines(name: str, value, t: str, indent: int, full: bool) -> list[str]:
    pad = "  " * indent
    body = _block(value, t, indent + (0 if element_type(t) else 1), full)
    if isinstance(body, str):
        return [f"{pad}{name}: {body}"]
    return [f"{pad}{name}:"] + body


def to_yaml(value, t: str, full: bool = False) -> str:
    """A message (or one of its fields, ``t`` its type string) as YAML-ish text, arrays truncated unless ``full``."""
    body = _block(value, t, 0, full)
    return body if isinstance(body, str) else "\n".join(body)


# ---------------------------------------------------------------- QoS

def matching_qos(publisher_qos: list, latched: bool = False, depth: int = 10, volatile: bool = False):
    """A subscription QoS every publisher is compatible with.

    Reliable unless a publisher is best-effort (a reliable reader does not match a best-effort writer);
    transient-local when ``latched`` or every publisher offers it (else volatile: a transient-local
    reader does not match a volatile writer); ``volatile`` forces volatile (hz: history is no rate).
    """
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    best_effort = any(q.reliability == ReliabilityPolicy.BEST_EFFORT for q in publisher_qos)
    transient = latched or (bool(publisher_qos) and
                            all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in publisher_qos))
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if transient and not volatile
                      else DurabilityPolicy.VOLATILE)


def describe_qos(q) -> list[str]:
    # DDS discovery carries no history/depth of remote endpoints: rclpy reports UNKNOWN for them
    history = f"{q.history.name} ({q.depth})" if q.depth else f"{q.history.name} (not sent in discovery)"
    return [f"Reliability: {q.reliability.name}", f"Durability: {q.durability.name}", f"History (Depth): {history}"]


# ---------------------------------------------------------------- the node

def _make_tool_node(args, out):
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy
    from world_sim import ros_common as rc

    class TopicTool(Node):
        """Waits for discovery, then does the subcommand; run_node spins it until ``finished``."""

        def __init__(self):
            # a leading underscore hides the node from `ros2 node list`
            super().__init__(f"_topics_{os.getpid()}", enable_rosout=False, start_parameter_services=False)
            self.finished = False
            self.exit_code = 0
            self.t_start = time.monotonic()
            self.t_last_msg = None
            self.sub = None
            self.received = 0
            self.stamps_s: list[float] = []
            self.t_subscribed = None
            self.settle = False              # echo --once of a transient-local topic: see LATCH_GAP_S
            self.pending = None
            self.t_first_msg = None
            self.create_timer(POLL_S, self._user_errors(self._tick), clock=rc.steady_clock())

        def _user_errors(self, fn):
            """A callback whose ToolError ends the tool with its message (guard: anything else, with a traceback)."""
            def wrapped(*a):
                try:
                    return fn(*a)
                except ToolError as exc:
                    self.fail(str(exc))
            return rc.guard(self, wrapped)

        # -- helpers
        def fail(self, message: str) -> None:
            print(f"topics.py: error: {message}", file=sys.stderr, flush=True)
            self.exit_code, self.finished = 1, True

        def emit(self, text: str) -> None:
            try:
                print(text, file=out, flush=True)
            except BrokenPipeError:            # `... | head`: the reader is gone, stop quietly
                self.finished = True

        def waited_s(self) -> float:
            return time.monotonic() - self.t_start

        def topic_types(self) -> dict[str, list[str]]:
            return dict(self.get_topic_names_and_types())

        def unknown_topic(self, topics: dict) -> None:
            seen = ", ".join(sorted(topics)) or "none"
            self.fail(f"unknown topic {args.topic!r}: not in the graph of ROS_DOMAIN_ID="
                      f"{os.environ['ROS_DOMAIN_ID']} after {args.wait_s:g} s (topics: {seen})")

        # -- the state machine, polled every POLL_S
        def _tick(self) -> None:
            if self.finished:
                return
            if self.sub is None:
                {"list": self._discover_list, "info": self._discover_info}.get(args.command,
                                                                                self._discover_and_subscribe)()
            if self.finished:
                return
            if args.command == "echo":
                self._check_echo_timeout()
            elif args.command == "hz":
                self._check_hz_done()

        def _discover_list(self) -> None:
            if self.waited_s() < args.wait_s:
                return
            for name, types in sorted(self.topic_types().items()):
                self.emit(f"{name} [{', '.join(types)}]")
            self.finished = True

        def _discover_info(self) -> None:
            if self.waited_s() < args.wait_s:
                return
            topics = self.topic_types()
            if args.topic not in topics:
                return self.unknown_topic(topics)
            pubs = self.get_publishers_info_by_topic(args.topic)
            subs = self.get_subscriptions_info_by_topic(args.topic)
            # node names read _NODE_NAME_UNKNOWN_ for about a second after discovery: give them time
            if args.verbose and self.waited_s() < 2 * args.wait_s and any(
                    e.node_name == "_NODE_NAME_UNKNOWN_" for e in pubs + subs):
                return
            lines = [f"Type: {', '.join(topics[args.topic])}", f"Publisher count: {len(pubs)}",
                     f"Subscription count: {len(subs)}"]
            if args.verbose:
                for title, ends in (("Publishers", pubs), ("Subscriptions", subs)):
                    lines.append(f"{title}:" + ("" if ends else " none"))
                    for e in ends:
                        lines += [f"  - Node name: {e.node_name}", f"    Node namespace: {e.node_namespace}",
                                  f"    Topic type: {e.topic_type}", f"    Endpoint type: {e.endpoint_type.name}"]
                        lines += ["    " + s for s in describe_qos(e.qos_profile)]
            self.emit("\n".join(lines))
            self.finished = True

        def _discover_and_subscribe(self) -> None:
            topics = self.topic_types()
            if args.topic not in topics:
                if args.msg_class is None and self.waited_s() >= args.wait_s:
                    self.unknown_topic(topics)
                return
            pubs = self.get_publishers_info_by_topic(args.topic)
            if not pubs:
                return          # their QoS decides ours: wait for a publisher (Ctrl-C, --timeout-s)
            if args.msg_class is None:
                types = topics[args.topic]
                if len(types) != 1:
                    return self.fail(f"topic {args.topic!r} has several types ({', '.join(types)}): give TYPE")
                args.type = types[0]
                args.msg_class = get_message(args.type)
                if args.command == "echo" and args.field:
                    args.field_type = field_type_of(args.msg_class, args.field)
            elif canonical_type(args.type) not in topics[args.topic]:
                return self.fail(f"topic {args.topic!r} has type {', '.join(topics[args.topic])}, not {args.type!r}")
            if args.command == "hz":
                qos = matching_qos([p.qos_profile for p in pubs], depth=100, volatile=True)
                # raw: only the arrival time matters, skip deserialising (observations are large)
                self.sub = self.create_subscription(args.msg_class, args.topic, self._user_errors(self._on_stamp),
                                                    qos, raw=True)
            else:
                depth = args.qos_depth or (1 if args.count == 1 else 10)
                qos = matching_qos([p.qos_profile for p in pubs], latched=args.qos_latched, depth=depth)
                self.settle = args.count == 1 and qos.durability == DurabilityPolicy.TRANSIENT_LOCAL
                self.sub = self.create_subscription(args.msg_class, args.topic,
                                                    self._user_errors(self._on_message), qos)
            self.t_subscribed = time.monotonic()

        # -- echo
        def _on_message(self, msg) -> None:
            if self.finished:
                return
            now = time.monotonic()
            if self.settle:                 # keep the newest of the history burst; _tick prints it
                self.pending, self.t_last_msg = msg, now
                self.t_first_msg = self.t_first_msg or now
                return
            self._print(msg)

        def _print(self, msg) -> None:
            if args.field:
                text = to_yaml(get_field(msg, args.field), args.field_type, args.full)
            else:
                text = to_yaml(msg, canonical_type(args.type), args.full)
            self.emit(text + "\n---")
            self.received += 1
            self.t_last_msg = time.monotonic()
            if args.count and self.received >= args.count:
                self.finished = True

        def _check_echo_timeout(self) -> None:
            if self.pending is not None:
                now = time.monotonic()
                if now - self.t_last_msg >= LATCH_GAP_S or now - self.t_first_msg >= LATCH_CAP_S:
                    self._print(self.pending)
                return
            if args.timeout_s is None:
                return
            # counted from the subscription (or the end of the discovery wait): discovery alone takes up to 3 s
            since = self.t_last_msg or self.t_subscribed or self.t_start + args.wait_s
            if time.monotonic() - since >= args.timeout_s:
                after = f" after {self.received} message(s)" if self.received else ""
                pubs = f"{self.sub.get_publisher_count()} matched publisher(s)" if self.sub else "no publisher found"
                self.fail(f"no message on {args.topic!r} within {args.timeout_s:g} s{after} ({pubs})")

        # -- hz
        def _on_stamp(self, _raw) -> None:
            self.stamps_s.append(time.monotonic())

        def _check_hz_done(self) -> None:
            if self.sub is None:
                if self.waited_s() >= args.wait_s + args.duration_s:
                    self.fail(f"no publisher on {args.topic!r} within {args.wait_s + args.duration_s:g} s")
                return
            enough = len(self.stamps_s) > args.window
            if not enough and time.monotonic() - self.t_subscribed < args.duration_s:
                return
            stamps = self.stamps_s[:args.window + 1]
            if len(stamps) < 2:
                return self.fail(f"{len(stamps)} message(s) on {args.topic!r} in {args.duration_s:g} s: "
                                 f"need 2 for a rate ({self.sub.get_publisher_count()} matched publishers)")
            periods = [b - a for a, b in zip(stamps, stamps[1:])]
            mean = statistics.fmean(periods)
            rate = 1.0 / mean if mean > 0 else math.inf
            std = statistics.pstdev(periods)
            self.emit(f"average rate: {rate:.3f} Hz, period min {min(periods):.4f} s, max {max(periods):.4f} s, "
                      f"std dev {std:.5f} s over {len(periods)} periods")
            self.emit(f"topic={args.topic} rate_hz={rate:.4f} samples={len(stamps)} min_period_s={min(periods):.5f} "
                      f"max_period_s={max(periods):.5f} std_period_s={std:.6f} span_s={stamps[-1] - stamps[0]:.3f}")
            self.finished = True

    return TopicTool()


# ---------------------------------------------------------------- command line

def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--wait-s", type=float, default=WAIT_S,
                        help="discovery time: list/info wait this long, echo/hz at most this long for a "
                             f"publisher (default {WAIT_S:g})")
    sub = ap.add_subparsers(dest="command", required=True)
    sub.add_parser("list", parents=[common], help="every topic with its type(s): 'name [type]' per line")
    info = sub.add_parser("info", parents=[common], help="type and publisher/subscription counts of a topic")
    info.add_argument("topic")
    info.add_argument("-v", "--verbose", action="store_true", help="each endpoint's node and QoS")
    echo = sub.add_parser("echo", parents=[common], help="print the messages of a topic as YAML-ish text")
    echo.add_argument("topic")
    echo.add_argument("type", nargs="?", help="e.g. coverage_interfaces/msg/GnnPacket (default: from the graph)")
    echo.add_argument("--once", action="store_true", help="print one message and exit (same as --count 1)")
    echo.add_argument("--count", type=int, default=0, help="exit after N messages (default: until Ctrl-C)")
    echo.add_argument("--field", help="print only this field, a dotted path: lambdas, pose.position, costs.0")
    echo.add_argument("--timeout-s", type=float, help="exit 1 when no message arrives for this long after discovery")
    echo.add_argument("--qos-latched", action="store_true",
                      help="transient-local whatever the publishers offer (default: match them)")
    echo.add_argument("--qos-depth", type=int, help="subscription history depth (default 10; 1 with --once)")
    echo.add_argument("--full", action="store_true", help=f"print arrays of more than {ARRAY_MAX} items in full")
    hz = sub.add_parser("hz", parents=[common], help="message rate of a topic")
    hz.add_argument("topic")
    hz.add_argument("type", nargs="?", help="message type (default: from the graph)")
    hz.add_argument("--window", type=int, default=50, help="stop after this many periods (default 50)")
    hz.add_argument("--duration-s", type=float, default=10.0, help="or after this long (default 10)")
    return ap


def _check_args(args) -> None:
    """Validate what needs no graph, before rclpy starts: a bad type or field fails at once."""
    if getattr(args, "topic", None) is not None and not args.topic.startswith("/"):
        args.topic = "/" + args.topic
    args.msg_class = None
    if getattr(args, "type", None):
        args.msg_class = get_message(args.type)
    if args.command == "echo":
        if args.once:
            args.count = 1
        if args.count < 0:
            raise ToolError(f"--count must be >= 0, got {args.count}")
        if args.field and args.msg_class is not None:
            args.field_type = field_type_of(args.msg_class, args.field)
    if args.command == "hz" and args.window < 1:
        raise ToolError(f"--window must be >= 1, got {args.window}")


def apply_ros_environment() -> None:
    """This project's DDS settings into os.environ before rclpy.init (the swarm's domain if ROS_DOMAIN_ID is set)."""
    domain_set = os.environ.get("ROS_DOMAIN_ID", "") != ""
    try:
        env = ros_environment()
    except FileNotFoundError as exc:
        raise ToolError(f"{exc} (Fast DDS would fall back to multicast on every interface)") from exc
    os.environ.update(env)
    if not domain_set:
        print(f"topics.py: note: ROS_DOMAIN_ID is not set; using the free domain {env['ROS_DOMAIN_ID']}, where "
              f"nothing runs. Set ROS_DOMAIN_ID to the swarm's domain.", file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    out = sys.stdout
    try:
        _check_args(args)
        apply_ros_environment()
    except ToolError as exc:
        print(f"topics.py: error: {exc}", file=sys.stderr)
        return 1
    from world_sim import ros_common as rc
    # run_node logs its life cycle on stdout (a node's log); keep stdout for the tool's output.
    with open(os.devnull, "w") as quiet, contextlib.redirect_stdout(quiet):
        return rc.run_node(lambda: _make_tool_node(args, out), argv=[])


def entry() -> None:
    """Console entry point (``coverage-topics``): ``os._exit`` after the tool, which skips Fast DDS's static
    destructors, which can hang (ros_common.exit_process)."""
    from world_sim import ros_common as rc
    rc.exit_process(main())


if __name__ == "__main__":
    entry()
