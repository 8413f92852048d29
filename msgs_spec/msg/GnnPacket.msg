# One GNN message-passing packet: a robot's features for one layer/hop, sent to in-range neighbours.
std_msgs/Header header        # stamp = send time; frame_id = world frame
string sender                 # robot namespace, e.g. robot_3
uint32 step                   # simulation/control step index
uint8 layer                   # GNN layer index (0-based)
uint8 hop                     # graph-filter hop index within the layer (0-based)
uint16 sender_degree          # number of in-range neighbours of the sender (self not counted)
float64 sender_x_m            # sender position x [m], world frame
float64 sender_y_m            # sender position y [m], world frame
float32[] features            # feature vector (unitless), length = layer width
