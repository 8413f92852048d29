# One GNN message-passing packet, sent on /<sender>/gnn to in-range neighbours.
# MODE_EXACT: one round (layer, hop) of the exact graph filter; features = that hop's value.
# MODE_DELAYED: the delayed graph filter's one packet per step; features = every layer's hop values
#   0..K-1 of the sender's previous step, layer after layer, concatenated (layer and hop are 0).
uint8 MODE_EXACT = 0
uint8 MODE_DELAYED = 1
std_msgs/Header header        # stamp = simulation time of the step (step * dt); frame_id = world frame
uint64 run_id                 # run identity drawn by the launcher, announced on /world/info; other ids are dropped
string sender                 # robot namespace, e.g. robot_3 (must match the topic's namespace)
uint32 step                   # simulation/control step index
uint8 mode                    # MODE_EXACT or MODE_DELAYED
uint8 layer                   # GNN layer index (0-based)
uint8 hop                     # graph-filter hop index within the layer (0-based)
uint16 sender_degree          # number of in-range neighbours of the sender at this step (self not counted)
float64 sender_x_m            # sender position x [m], world frame
float64 sender_y_m            # sender position y [m], world frame
float32[] features            # feature vector (unitless), length = layer width (exact) or K * sum of widths (delayed)
