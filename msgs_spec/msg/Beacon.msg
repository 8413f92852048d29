# Radio beacon: the first round of every control step. Each robot broadcasts its position on the
# beacon topic of its cell (/swarm/beacon/cell_<col>_<row>, the cell the tick gives it; or the one
# shared topic /swarm/beacon); every receiver keeps only senders within its communication radius r_c
# (range filter at the receiver, like a radio), which gives it its neighbour set and degree.
std_msgs/Header header        # stamp = simulation time of the step [s]; frame_id = world frame
uint64 run_id                 # run identity drawn by the launcher, announced on /world/info; other ids are dropped
string sender                 # robot namespace, e.g. robot_3
uint16 robot_id               # robot index i of namespace robot_<i>
uint32 step                   # control step index the position belongs to
float64 x_m                   # sender position x [m], world frame
float64 y_m                   # sender position y [m], world frame
