"""What the three ROS 2 nodes of the stack share: topic names, QoS, and a clean process life cycle.

``run_node`` is every node process's main loop: rclpy.init without rclpy's signal handlers (SIGTERM
and SIGINT set a stop flag instead), the EventsExecutor (field notes: about 3x the
SingleThreadedExecutor on many small messages), and on the way out ``executor.shutdown()`` before
``destroy_node()`` and ``rclpy.shutdown()`` (without that order the EventsExecutor can hang in the
DDS participant destructor).  A faulthandler watchdog (a C thread, so it also fires when the hang
holds the GIL) dumps the stacks and exits if the teardown still hangs, and the kernel sends the node
SIGTERM when its parent (the launcher) dies, so no node outlives its launcher.
"""
from __future__ import annotations

import ctypes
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
    code = 0
    try:
        node = make_node()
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
            while not stop and not getattr(node, "finished", False):
                executor.spin_once(timeout_sec=0.1)
                err = getattr(node, "fatal", None)
                if err is not None:
                    raise err
        finally:
            if prof is not None:
                prof.disable()
                name = (node.get_namespace().strip("/") + "_" if node.get_namespace() != "/" else "") + node.get_name()
                prof.dump_stats(os.path.join(prof_dir, f"{name}.prof"))
        code = int(getattr(node, "exit_code", 0))
    except Exception:       # a node error ends the process with a traceback in its log
        traceback.print_exc()
        code = 1
    finally:
        if stop:
            print(f"[{time.strftime('%H:%M:%S')}] stopping on {stop.reason}", flush=True)
        # Watchdog: if the DDS teardown hangs, dump the stacks and leave (the launcher then cleans the
        # shared memory).  faulthandler's timer is a C thread: it fires even when the hang is inside a
        # C++ call that holds the GIL, where a Python timer thread would never run.
        import faulthandler
        print(f"[{time.strftime('%H:%M:%S')}] teardown (watchdog {exit_grace_s:g} s)", flush=True)
        faulthandler.dump_traceback_later(exit_grace_s, exit=True, file=sys.stderr)
        try:
            if node is not None and hasattr(node, "close"):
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


def guard(node, fn):
    """Wrap a callback: an exception is stored on the node (run_node re-raises it) instead of lost."""
    def wrapped(*args):
        try:
            return fn(*args)
        except Exception as exc:  # noqa: BLE001 - re-raised by run_node
            if getattr(node, "fatal", None) is None:
                node.fatal = exc
    return wrapped
