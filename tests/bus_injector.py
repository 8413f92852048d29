"""A hostile operator on a running swarm's domain, for the stack tests: publishes well-formed messages
of every type whose field values are invalid, or whose run id is another run's.  It reads the run id
and the step from the bus, as any participant can.

    python tests/bus_injector.py --mode flood --robots 6 --features 32 --period-s 0.2
    python tests/bus_injector.py --mode forged-info --at-step 20      # case 2: WorldInfo(num_robots=N+1)
    python tests/bus_injector.py --mode bad-costs --at-step 5         # case 3: NaN and empty CoverageCosts
    python tests/bus_injector.py --mode future-tick --at-step 3       # case 4: StepTick(step=1e9)
    python tests/bus_injector.py --mode bad-weights --at-step 3       # case 5: malformed DualWeights
    python tests/bus_injector.py --mode revive --robot 2              # case 7: RobotStatus(ready) once a second

It prints "injector: ready" once its publishers exist and "injected: <what> at step <t>" per burst,
and stops on SIGTERM.
"""
from __future__ import annotations

import argparse
import array
import math
import signal

MODES = ("flood", "forged-info", "bad-costs", "future-tick", "bad-weights", "revive")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--mode", required=True, choices=MODES)
    ap.add_argument("--robots", type=int, default=6)
    ap.add_argument("--features", type=int, default=32, help="the correct width of a layer-0 GNN packet")
    ap.add_argument("--at-step", type=int, default=0, help="one-shot modes fire once the tick reaches this step")
    ap.add_argument("--robot", type=int, default=0, help="revive: the robot whose readiness is forged")
    ap.add_argument("--period-s", type=float, default=0.5)
    ap.add_argument("--dual-period-steps", type=int, default=10, help="the run's dual.period_steps (bad-weights)")
    args = ap.parse_args()

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from geometry_msgs.msg import PoseStamped, TwistStamped
    from coverage_interfaces.msg import (Beacon, CoverageCosts, DualWeights, FieldObservation, GnnPacket,
                                         RobotStatus, StepTick, WorldInfo)
    from world_sim import ros_common as rc

    stop = rc.StopFlag()
    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    rc.set_parent_death_signal()
    rclpy.init(signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node = rclpy.create_node("bus_injector")
    n = args.robots
    # Transient-local publishers match both latched and volatile subscribers.
    q = rc.qos(8, latched=True)
    pub = {"info": node.create_publisher(WorldInfo, rc.WORLD_INFO, q),
           "tick": node.create_publisher(StepTick, rc.TICK, q),
           "costs": node.create_publisher(CoverageCosts, rc.COSTS, q),
           "dual": node.create_publisher(DualWeights, rc.DUAL, q),
           "beacon": node.create_publisher(Beacon, rc.BEACON, q),
           "status": node.create_publisher(RobotStatus, rc.STATUS, q),
           "cmd": node.create_publisher(TwistStamped, rc.robot_topic(0, "cmd_vel"), rc.qos(10))}
    gnn = [node.create_publisher(GnnPacket, rc.robot_topic(i, "gnn"), q) for i in range(n)]
    obs = [node.create_publisher(FieldObservation, rc.robot_topic(i, "observation"), q) for i in range(n)]
    pose = [node.create_publisher(PoseStamped, rc.robot_topic(i, "pose"), q) for i in range(n)]

    state = {"info": None, "step": -1, "num_steps": 0, "fired": False}
    node.create_subscription(WorldInfo, rc.WORLD_INFO, lambda m: state.__setitem__("info", m) if m.run_id and
                             m.num_robots == n and state["info"] is None else None, rc.qos(1, latched=True))

    genuine = {}                                        # step -> world_sim's tick (replayed later)

    def on_tick(m):
        if state["info"] is not None and m.run_id == state["info"].run_id and m.step <= m.num_steps < 2**31:
            state["step"], state["num_steps"] = max(state["step"], int(m.step)), int(m.num_steps)
            genuine.setdefault(int(m.step), m)

    node.create_subscription(StepTick, rc.TICK, on_tick, rc.qos(1, latched=True))

    def stamp(msg, step):
        msg.header.stamp.sec, msg.header.stamp.nanosec = rc_stamp(step)
        return msg

    def rc_stamp(step):
        ns = int(round(step * state["info"].dt_s * 1e9))
        return ns // 1_000_000_000, ns % 1_000_000_000

    def packet(rid, sender, step, width, value=0.5, x=None, layer=0):
        mid = state["info"].size_m / 2
        m = GnnPacket(run_id=rid, sender=sender, step=step, mode=GnnPacket.MODE_EXACT, layer=layer, hop=0,
                      sender_degree=1, sender_x_m=mid if x is None else x, sender_y_m=mid)
        m.features = array.array("f", [value] * width)
        return m

    cell_pubs = {}

    def cell_beacons():
        """A publisher on every beacon cell topic the graph shows (runtime.beacon_mode cells)."""
        for name, _ in node.get_topic_names_and_types():
            if name.startswith("/swarm/beacon/cell_") and name not in cell_pubs:
                cell_pubs[name] = node.create_publisher(Beacon, name, q)
        return list(cell_pubs.values())

    def flood(t):
        info = state["info"]
        rid, other, mid, m, s = info.run_id, info.run_id ^ 0x5A5A5A5A, info.size_m / 2, info.num_fields, t + 1
        w = args.features
        wi = WorldInfo()
        for k in ("seed", "formulation", "num_robots", "num_fields", "size_m", "resolution_m_per_px",
                  "comm_radius_m", "dt_s", "cost_ref_m2", "thresholds"):
            setattr(wi, k, getattr(info, k))
        bad_info = [WorldInfo(**{**{k: getattr(wi, k) for k in ("seed", "formulation", "num_fields", "size_m",
                                                                  "resolution_m_per_px", "comm_radius_m",
                                                                  "dt_s", "thresholds")},
                                 "run_id": rid, "num_robots": n + 1, "cost_ref_m2": info.cost_ref_m2})]
        wi.run_id = other                                                   # another run's, valid otherwise
        bad_info.append(wi)
        for msg in bad_info:
            pub["info"].publish(msg)
        ns, everyone = state["num_steps"], list(range(n))
        zeros = [0] * n                                 # plausible beacon cells (runtime.beacon_mode cells)
        for msg in (StepTick(run_id=rid, step=1_000_000_000, num_steps=ns, live=everyone, cells=zeros),
                    StepTick(run_id=rid, step=s, num_steps=2**31, live=everyone, cells=zeros),
                    StepTick(run_id=rid, step=s, num_steps=ns, live=[n + 5], cells=[0]),
                    StepTick(run_id=rid, step=s, num_steps=ns, live=everyone, cells=[10**6] * n),
                    StepTick(run_id=other, step=s, num_steps=ns, live=everyone, cells=zeros)):
            pub["tick"].publish(stamp(msg, 0))
        if t >= 2 and t - 2 in genuine:                 # a replay of a past tick (a fabricated plausible one
            pub["tick"].publish(genuine[t - 2])         # is a lie no validator can catch: docs, trust model)
        nan = math.nan
        for msg in (CoverageCosts(run_id=rid, step=s, costs=[nan] * m, max_cost=nan, live_robots=n,
                                  positions_m=[mid] * 2 * n, live=list(range(n))),
                    CoverageCosts(run_id=rid, step=s),                                          # empty
                    CoverageCosts(run_id=rid, step=s, costs=[1.0] * (m + 3), max_cost=1.0, live_robots=n,
                                  positions_m=[mid] * 2 * n, live=list(range(n))),
                    CoverageCosts(run_id=other, step=s, costs=[0.5] * m, max_cost=0.5, live_robots=n,
                                  positions_m=[mid] * 2 * n, live=list(range(n)))):
            pub["costs"].publish(msg)
        form = info.formulation
        for msg in (DualWeights(run_id=rid, valid_from_step=0, formulation=form, lambdas=[nan] * m, update_index=0),
                    DualWeights(run_id=rid, valid_from_step=0, formulation=form, lambdas=[1.0] * (m - 1),
                                update_index=0),
                    DualWeights(run_id=rid, valid_from_step=7, formulation=form, lambdas=[1.0 / m] * m,
                                update_index=1),
                    DualWeights(run_id=rid, valid_from_step=0, formulation=form, lambdas=[-1.0] + [2.0 / (m - 1)] *
                                (m - 1), update_index=0),
                    DualWeights(run_id=other, valid_from_step=0, formulation=form, lambdas=[1.0] + [0.0] * (m - 1),
                                update_index=0)):
            pub["dual"].publish(msg)
        for b in (Beacon(run_id=rid, sender="robot_99", robot_id=99, step=s, x_m=mid, y_m=mid),
                  Beacon(run_id=rid, sender="robot_5", robot_id=1, step=s, x_m=mid, y_m=mid),
                  Beacon(run_id=rid, sender="robot_1", robot_id=1, step=s, x_m=nan, y_m=mid),
                  Beacon(run_id=rid, sender="robot_1", robot_id=1, step=s, x_m=-1e6, y_m=mid),
                  Beacon(run_id=rid, sender="robot_1", robot_id=1, step=1_000_000, x_m=mid, y_m=mid),
                  Beacon(run_id=other, sender="robot_1", robot_id=1, step=s, x_m=mid, y_m=mid)):
            pub["beacon"].publish(stamp(b, 0))
            for cell_pub in cell_beacons():                # the cell topics the robots listen on
                cell_pub.publish(stamp(b, 0))
        for i in range(n):
            me = f"robot_{i}"
            for p in (packet(rid, me, s, w + 3), packet(rid, me, s, w, nan), packet(rid, me, s, w, math.inf),
                      packet(rid, "robot_99", s, w), packet(rid, me, 1_000_000, w), packet(rid, me, s, w, x=-1e6),
                      packet(rid, me, s, 20_000), packet(rid, me, s, w, layer=99), packet(other, me, s, w)):
                gnn[i].publish(p)
            if t >= 2:
                gnn[i].publish(packet(rid, me, t - 2, w))                       # a step every robot is past
            win = 64
            for o in (FieldObservation(run_id=rid, robot=me, step=s, width_px=3, height_px=3, num_fields=m,
                                       resolution_m_per_px=1.0, values=[0.0] * 9 * m, inside_world=b"\x01" * 9),
                      FieldObservation(run_id=rid, robot=me, step=s, width_px=win, height_px=win, num_fields=m,
                                       resolution_m_per_px=info.resolution_m_per_px,
                                       values=[nan] * win * win * m, inside_world=b"\x01" * win * win),
                      FieldObservation(run_id=rid, robot="robot_99", step=s, width_px=win, height_px=win,
                                       num_fields=m, resolution_m_per_px=info.resolution_m_per_px,
                                       values=[0.0] * win * win * m, inside_world=b"\x01" * win * win),
                      FieldObservation(run_id=rid, robot=me, step=s, width_px=300, height_px=300, num_fields=m,
                                       resolution_m_per_px=1.0, values=[0.0] * 300 * 300, inside_world=b""),
                      FieldObservation(run_id=other, robot=me, step=s, width_px=win, height_px=win, num_fields=m,
                                       resolution_m_per_px=info.resolution_m_per_px,
                                       values=[1.0] * win * win * m, inside_world=b"\x01" * win * win)):
                obs[i].publish(o)
            for x, y, st in ((nan, mid, s), (-1e6, mid, s), (mid, mid, 1_000_000)):
                ps = PoseStamped()
                ps.header.frame_id = "world"
                ps.pose.position.x, ps.pose.position.y = x, y
                pose[i].publish(stamp(ps, st))
            off = PoseStamped()
            off.header.frame_id = "world"
            off.header.stamp.nanosec = 100_000_000                             # off the dt grid
            off.pose.position.x = off.pose.position.y = mid
            pose[i].publish(off)
        for st in (RobotStatus(run_id=rid, robot="robot_99", robot_id=99, ready=True, controller="dcvt"),
                   RobotStatus(run_id=rid, robot="robot_4", robot_id=1, ready=True, controller="dcvt"),
                   RobotStatus(run_id=rid, robot="robot_1", robot_id=1, ready=True, controller="x" * 10_000),
                   RobotStatus(run_id=other, robot="robot_1", robot_id=1, ready=True, controller="dcvt")):
            pub["status"].publish(st)
        for vx, st in ((nan, s), (math.inf, s), (0.1, 1_000_000), (1e9, 0)):   # last: stale and over-speed
            c = TwistStamped()
            c.twist.linear.x = vx
            pub["cmd"].publish(stamp(c, st))
        c = TwistStamped()
        c.header.stamp.nanosec = 100_000_000                               # off the dt grid
        pub["cmd"].publish(c)

    def one_shot(t):
        info = state["info"]
        rid = info.run_id
        if args.mode == "forged-info":
            wi = WorldInfo(run_id=rid, seed=info.seed, formulation=info.formulation, num_robots=n + 1,
                           num_fields=info.num_fields, size_m=info.size_m,
                           resolution_m_per_px=info.resolution_m_per_px, comm_radius_m=info.comm_radius_m,
                           dt_s=info.dt_s, cost_ref_m2=info.cost_ref_m2, thresholds=info.thresholds)
            pub["info"].publish(wi)
        elif args.mode == "bad-costs":
            pub["costs"].publish(CoverageCosts(run_id=rid, step=t + 1, costs=[math.nan] * info.num_fields,
                                               max_cost=math.nan, live_robots=n,
                                               positions_m=[1.0] * 2 * n, live=list(range(n))))
            pub["costs"].publish(CoverageCosts(run_id=rid, step=t + 2))
        elif args.mode == "future-tick":
            pub["tick"].publish(StepTick(run_id=rid, step=1_000_000_000, num_steps=state["num_steps"],
                                         live=list(range(n)), lockstep=False))
        elif args.mode == "bad-weights":
            # the update in force now (its schedule right), with the wrong number of weights
            k = t // args.dual_period_steps
            pub["dual"].publish(DualWeights(run_id=rid, valid_from_step=k * args.dual_period_steps,
                                            formulation=info.formulation, lambdas=[0.1] * (info.num_fields + 4),
                                            update_index=k))
        return True

    def burst():
        t = state["step"]
        if state["info"] is None or t < 0:
            return
        if args.mode == "flood":
            flood(t)
        elif args.mode == "revive":
            st = RobotStatus(run_id=state["info"].run_id, robot=f"robot_{args.robot}", robot_id=args.robot,
                             ready=True, controller="dcvt")
            pub["status"].publish(st)
        elif state["fired"] or t < args.at_step:
            return
        else:
            state["fired"] = one_shot(t)
        print(f"injected: {args.mode} at step {t}", flush=True)

    node.create_timer(1.0 if args.mode == "revive" else args.period_s, burst)
    print("injector: ready", flush=True)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    try:
        while not stop:
            ex.spin_once(timeout_sec=0.1)
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
