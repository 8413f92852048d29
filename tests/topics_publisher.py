"""Publisher for tests/test_topics.py: a latched DualWeights and GnnPacket, and a best-effort pose at 20 Hz.

    python tests/topics_publisher.py        # runs until SIGTERM/SIGINT
"""

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from coverage_interfaces.msg import DualWeights, GnnPacket
from geometry_msgs.msg import PoseStamped
from world_sim import ros_common as rc

RATE_HZ = 20.0
LAMBDAS = [0.25, 0.75]
POSITION_M = (1.5, -2.0, 0.25)
FEATURES = 40                    # more than topics.py's ARRAY_MAX: printed truncated


class TestPublisher(Node):
    def __init__(self):
        super().__init__("topics_test_publisher")
        self.pub_dual = self.create_publisher(DualWeights, "/test/dual_weights", rc.qos(depth=1, latched=True))
        self.pub_dual.publish(DualWeights(formulation="fair", lambdas=LAMBDAS, slack=[0.0, -0.1], update_index=3))
        self.pub_gnn = self.create_publisher(GnnPacket, "/test/gnn", rc.qos(depth=1, latched=True))
        self.pub_gnn.publish(GnnPacket(sender="robot_3", step=7, layer=1, hop=2,
                                       features=[0.1 * i for i in range(FEATURES)]))
        # best effort, like pac-ws's poses: a reliable reader would never match it
        self.pub_pose = self.create_publisher(PoseStamped, "/test/pose", QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=5, reliability=ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.VOLATILE))
        self.create_timer(1.0 / RATE_HZ, self._publish_pose, clock=rc.steady_clock())

    def _publish_pose(self):
        msg = PoseStamped()
        msg.header.frame_id = "world"
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = POSITION_M
        self.pub_pose.publish(msg)


if __name__ == "__main__":
    rc.exit_process(rc.run_node(TestPublisher))
