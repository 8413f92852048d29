"""What the three ROS 2 nodes of the stack share: topic names, QoS, and a clean process life cycle.

``run_node`` is every node process's main loop: rclpy.init without rclpy's signal handlers (SIGTERM
and SIGINT set a stop flag instead), the EventsExecutor (field notes: about 3x the
SingleThreadedExecutor on many small messages), and on the way out ``executor.shutdown()`` before
``destroy_node()`` and ``rclpy.shutdown()`` (without that order the EventsExecutor can hang in the
DDS participant destructor).  A faulthandler watchdog (a C thread, so it also fires when the hang
holds the GIL) dumps the stacks and exits if the teardown still hangs, and the kernel sends the node
SIGTERM when its parent (the launcher) dies, so no node outlives its launcher.  In a recorded run
(``runtime.record``) a node first waits, at most ``ACK_WAIT_S``, until every matched reader has
acknowledged what it published, so the bag recorder, stopped after every other node, holds it all.
"""
from __future__ import annotations

import ctypes
import functools
import os
import signal
import sys
import time
import traceback

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

# Topics.  Per-robot topics live in the robot's namespace robot_<i>.
CLOCK = "/clock"
TICK = "/world/tick"
WORLD_INFO = "/world/info"
COSTS = "/coverage/costs"
DUAL = "/coverage/dual_weights"
BEACON = "/swarm/beacon"
STATUS = "/swarm/status"


# A recorded run's node waits at most this long at exit for its last messages to be acknowledged:
# Fast DDS readers acknowledge on the writer's periodic heartbeat, every 3 s by default (measured:
# 2.75 s after the last write, so a 2 s budget expired on most writers).
ACK_WAIT_S = 4.0

# spin_once returns this often without events, to see a stop signal (its Python handler runs only
# between spins). Each wake-up costs CPU: at 0.1 s an idle node spent ~3 ms per second on them.
STOP_POLL_S = 0.5
# The executor's own loop (the lean path) is ended instead by the first guarded callback that runs
# after the signal (its Python handler runs with that callback; every node has a guarded timer of at
# most 2 s), and returns without events only this often. A return costs far more than a timer
# callback: an idle EventsExecutor node spent 0.51 ms/s returning every 0.5 s, 0.06 ms/s every 5 s,
# and 0.17 ms/s every 5 s with a 0.5 s timer.
SPIN_BACKSTOP_S = 5.0

# A node whose DDS teardown hangs (a known EventsExecutor / Fast DDS issue, see the field notes) is
# ended by faulthandler: exit code 1 and this marker (faulthandler's own text) in its log.
TEARDOWN_HUNG_MARK = "Timeout ("


def ns(robot: int) -> str:
    return f"robot_{robot}"


def robot_topic(robot: int, name: str) -> str:
    """'/robot_<i>/<name>' for name in pose, cmd_vel, observation, gnn."""
    return f"/{ns(robot)}/{name}"


def qos(depth: int = 10, latched: bool = False) -> QoSProfile:
    """Reliable, keep-last ``depth``; ``latched`` = transient-local (late joiners get the history)."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


# Every reader of ours keeps at least this many samples.  On a keyless topic a forger's writer shares
# the reader's keep-last history with the genuine one: a shallow reader (depth 1 for latched state)
# lets one forged sample, arriving before the genuine one is taken, evict it.
INPUT_DEPTH = 64


def input_qos(depth: int = 1) -> QoSProfile:
    """A reader of one of our latched topics: reliable, transient-local, depth >= INPUT_DEPTH."""
    return qos(max(depth, INPUT_DEPTH), latched=True)


def sensor_qos(depth: int = 5) -> QoSProfile:
    """Best effort, volatile: matches both reliable and best-effort publishers (real robots' drivers)."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)


def steady_clock():
    """A steady clock for timers: under use_sim_time a ROS-time timer would wait for /clock forever."""
    from rclpy.clock import Clock, ClockType
    return Clock(clock_type=ClockType.STEADY_TIME)


def set_parent_death_signal(sig: int = signal.SIGTERM) -> None:
    """Ask the kernel to send ``sig`` to this process when its parent dies (Linux prctl)."""
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, int(sig), 0, 0, 0)       # PR_SET_PDEATHSIG
    except OSError:
        pass


class StopFlag:
    def __init__(self):
        self.reason: str | None = None

    def __call__(self, signum, _frame):
        self.reason = signal.Signals(signum).name

    def __bool__(self):
        return self.reason is not None


def run_node(make_node, argv: list[str] | None = None, exit_grace_s: float = 5.0) -> int:
    """Create the node with ``make_node()`` after rclpy.init, spin it until it finishes or is stopped.

    The node may set ``node.finished = True`` (and ``node.exit_code``) to end the process itself.
    Returns the exit code (0: stopped by signal or finished cleanly).
    """
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.signals import SignalHandlerOptions

    stop = StopFlag()
    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    set_parent_death_signal()
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    node = executor = None
    half_built = False
    code = 0
    try:
        node = make_node()
        node.stop_flag = stop            # seen by guard() after each callback
        executor = EventsExecutor()
        executor.add_node(node)
        prof_dir = os.environ.get("COVERAGE_PROFILE_DIR")      # developer aid: cProfile each node
        # (COVERAGE_PROFILE_CPU=1: main-thread CPU time; the default, wall time, counts waiting too)
        prof = None
        if prof_dir:
            import cProfile
            prof = cProfile.Profile(time.thread_time) if os.environ.get("COVERAGE_PROFILE_CPU") else cProfile.Profile()
            prof.enable()
        try:
            cfg = getattr(node, "cfg", None)
            if cfg is not None and cfg.runtime.packet_path == "lean":
                # The executor's own loop runs the callbacks; it returns when guard() sees the node
                # finished, failed or stopped, or every SPIN_BACKSTOP_S.
                from rclpy.task import Future
                node.spin_done = Future()
                spin = functools.partial(executor.spin_until_future_complete, node.spin_done,
                                         timeout_sec=SPIN_BACKSTOP_S)
            else:
                spin = functools.partial(executor.spin_once, timeout_sec=STOP_POLL_S)
            while not stop and not _ended(node):
                spin()
        finally:
            if prof is not None:
                prof.disable()
                name = (node.get_namespace().strip("/") + "_" if node.get_namespace() != "/" else "") + node.get_name()
                prof.dump_stats(os.path.join(prof_dir, f"{name}.prof"))
        code = int(getattr(node, "exit_code", 0))
    except Exception as exc:       # a node error ends the process with a traceback in its log
        traceback.print_exc()
        code = 1
        if node is None:        # the constructor failed (a bad parameter or model) after its participant existed
            node, half_built = _node_under_construction(exc), True
    finally:
        if stop:
            print(f"[{time.strftime('%H:%M:%S')}] stopping on {stop.reason}", flush=True)
        if node is not None and not half_built:
            _wait_acked(node, ACK_WAIT_S)      # bounded by its own timeout, before the watchdog's
        # Watchdog: if the DDS teardown hangs, dump the stacks and leave (the launcher then cleans the
        # shared memory).  faulthandler's timer is a C thread: it fires even when the hang is inside a
        # C++ call that holds the GIL, where a Python timer thread would never run.
        import faulthandler
        print(f"[{time.strftime('%H:%M:%S')}] teardown (watchdog {exit_grace_s:g} s)", flush=True)
        faulthandler.dump_traceback_later(exit_grace_s, exit=True, file=sys.stderr)
        try:
            if node is not None and hasattr(node, "close") and not half_built:
                node.close()
            _phase("executor.shutdown")
            if executor is not None:
                executor.shutdown()
            _phase("destroy_node")
            if node is not None:
                node.destroy_node()
            _phase("rclpy.shutdown")
            rclpy.try_shutdown()
            _phase("done")
        finally:
            faulthandler.cancel_dump_traceback_later()
        sys.stdout.flush()
        sys.stderr.flush()
    return code


def _wait_acked(node, budget_s: float) -> None:
    """A recorded run (``node.cfg.runtime.record``): wait until each reliable publisher's data is
    acknowledged by every matched reader (the bag recorder among them), at most ``budget_s`` in all."""
    cfg = getattr(node, "cfg", None)
    if cfg is None or not cfg.runtime.record:
        return
    from rclpy.duration import Duration
    deadline = time.monotonic() + budget_s
    late = []
    for pub in list(node.publishers):
        left_ns = max(0, int((deadline - time.monotonic()) * 1e9))
        try:
            if not pub.wait_for_all_acked(Duration(nanoseconds=left_ns)):
                late.append(pub.topic_name)
        except Exception as exc:  # noqa: BLE001 - a teardown aid, never a reason to fail the exit
            late.append(f"{pub.topic_name} ({exc})")
    if late:
        print(f"[{time.strftime('%H:%M:%S')}] teardown: not acknowledged within {budget_s:g} s: {', '.join(late)}",
              flush=True)


def _node_under_construction(exc: BaseException):
    """The rclpy Node whose ``__init__`` raised ``exc`` (found in the traceback's frames), so that it is
    destroyed like any other: otherwise its DDS participant's shared memory stays in /dev/shm."""
    from rclpy.node import Node
    tb = exc.__traceback__
    while tb is not None:
        candidate = tb.tb_frame.f_locals.get("self")
        if isinstance(candidate, Node) and tb.tb_frame.f_code.co_name == "__init__":
            return candidate
        tb = tb.tb_next
    return None


def exit_process(code: int) -> None:
    """End a node process right after ``run_node``: flush stdio and ``os._exit``.

    Every DDS entity is destroyed and rclpy is shut down by then; a normal interpreter exit would
    still run Fast DDS's static destructors, which were seen to hang at 32+ processes (every process
    of a 32-robot exec-spawned run) after the watchdog had been disarmed.
    """
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def _phase(name: str) -> None:
    if os.environ.get("COVERAGE_DEBUG_SHUTDOWN"):
        print(f"[{time.strftime('%H:%M:%S')}] shutdown: {name}", flush=True)


def _ended(node) -> bool:
    """The node finished by itself (``node.finished``); raises the error a callback stored."""
    err = getattr(node, "fatal", None)
    if err is not None:
        raise err
    return bool(getattr(node, "finished", False))


def guard(node, fn):
    """Wrap a callback: an exception is stored on the node (run_node re-raises it) instead of lost.
    A node that is finished, failed or stopped (a signal: ``node.stop_flag``) after the callback ends
    run_node's spin (``node.spin_done``)."""
    def wrapped(*args):
        try:
            return fn(*args)
        except Exception as exc:  # noqa: BLE001 - re-raised by run_node
            if getattr(node, "fatal", None) is None:
                node.fatal = exc
        finally:
            if getattr(node, "finished", False) or getattr(node, "fatal", None) is not None \
                    or getattr(node, "stop_flag", None):
                done = getattr(node, "spin_done", None)
                if done is not None and not done.done():
                    done.set_result(True)
    return wrapped


# -- the one config schema as ROS parameters -----------------------------------------------------
def node_kwargs(base, overrides=()) -> dict:
    """The Node() arguments that must be known before the node exists: ``runtime.node_services``
    from the --config file (declare_config refuses a -p or params-file value that differs)."""
    from rclpy.parameter import Parameter
    on = bool(base.runtime.node_services)
    return dict(start_parameter_services=on, enable_rosout=on,
                parameter_overrides=[*overrides, Parameter("start_type_description_service", value=on)])


def declare_config(node, base):
    """Declare every config key as a read-only ROS parameter ``section.key`` (description = its
    source, range = its schema bounds), defaulting to ``base``; returns the Config the parameters
    give, checked by the schema.  So ``--ros-args -p runtime.step_timeout_s:=5.0`` and
    ``--params-file`` set any key; a mistyped or out-of-range value is a ConfigError naming it."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType
    from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
    from rclpy.parameter import Parameter
    from .config import ConfigError, config_from_flat, flatten, key_specs

    ptype = {float: ParameterType.PARAMETER_DOUBLE, int: ParameterType.PARAMETER_INTEGER,
             bool: ParameterType.PARAMETER_BOOL, str: ParameterType.PARAMETER_STRING,
             tuple: ParameterType.PARAMETER_INTEGER_ARRAY}
    values = flatten(base)
    flat = {}
    for spec in key_specs():
        d = ParameterDescriptor(name=spec.name, type=ptype[spec.type], read_only=True,
                                description=spec.source + (f"; one of {list(spec.choices)}" if spec.choices else ""))
        if spec.type is float and spec.lo is not None and spec.hi is not None:
            d.floating_point_range = [FloatingPointRange(from_value=float(spec.lo), to_value=float(spec.hi))]
        elif spec.type is int and spec.lo is not None:
            d.integer_range = [IntegerRange(from_value=int(spec.lo), to_value=int(2**63 - 1 if spec.hi is None
                                                                                    else spec.hi), step=1)]
        value = values[spec.name]
        try:
            if spec.type is tuple:
                p = node.declare_parameter(spec.name, Parameter.Type.INTEGER_ARRAY, d) if not value else \
                    node.declare_parameter(spec.name, [int(v) for v in value], d)
                got = p.value
                flat[spec.name] = [] if got is None else [int(v) for v in got]
            else:
                flat[spec.name] = node.declare_parameter(spec.name, value, d).value
        except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
            raise ConfigError(f"ROS parameter '{spec.name}': {exc}") from None
    cfg = config_from_flat(flat)
    if cfg.runtime.node_services != base.runtime.node_services:
        raise ConfigError("ROS parameter 'runtime.node_services' is read from --config before the node exists; "
                          f"set it there (got {cfg.runtime.node_services} against {base.runtime.node_services})")
    return cfg


def declare_options(node, options: dict) -> dict:
    """Declare a node's own read-only parameters ``{name: (default, description)}``; returns their values."""
    from rcl_interfaces.msg import ParameterDescriptor
    return {name: node.declare_parameter(name, default, ParameterDescriptor(description=text, read_only=True)).value
            for name, (default, text) in options.items()}


def split_argv(argv: list[str] | None) -> tuple[list[str], list[str]]:
    """(our arguments, ROS arguments): everything from the first ``--ros-args`` on is rclpy's."""
    import sys as _sys
    argv = list(_sys.argv[1:] if argv is None else argv)
    k = argv.index("--ros-args") if "--ros-args" in argv else len(argv)
    return argv[:k], argv[k:]


def base_config(argv: list[str] | None, description: str):
    """A node's command line: ``[--config run.toml] [--ros-args ...]``.  Returns (the TOML config,
    or the schema defaults, as the parameters' defaults; the ROS arguments).  A bad file is a
    ConfigError before rclpy starts."""
    import argparse
    from .config import load_config
    ours, ros_args = split_argv(argv)
    ap = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default=None, help="TOML config: the defaults of the ROS parameters "
                                                   "'<section>.<key>' (--ros-args -p / --params-file win)")
    args = ap.parse_args(ours)
    return load_config(args.config), ["--ros-args"] + ros_args[1:] if ros_args else []


def node_main(make_node, description: str):
    """A node module's ``main(argv) -> int``: its command line (``base_config``), then ``run_node``
    with ``make_node(base_config)``."""
    def main(argv: list[str] | None = None) -> int:
        base, ros_args = base_config(argv, description)
        return run_node(lambda: make_node(base), ros_args)
    return main


def params_file_text(node_name: str, parameters: dict) -> str:
    """A ROS 2 params file (``/**: ros__parameters:``; JSON is YAML) for one node."""
    import json
    return json.dumps({"/**": {"ros__parameters": parameters}}, indent=1) + "\n"
