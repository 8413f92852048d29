# Per-field coverage costs at one step, used by the dual coordinator and for logging.
std_msgs/Header header        # stamp = evaluation time
uint64 run_id                 # run identity drawn by the launcher, announced on /world/info; other ids are dropped
uint32 step                   # simulation/control step index
float64[] costs               # per-field coverage cost J_m (normalised units)
float64 max_cost              # max over fields of costs (normalised units)
uint16 live_robots            # number of robots alive/reporting at this step
float64[] positions_m         # robot positions at this step [m], world frame: x_0, y_0, x_1, y_1, ... (all N robots)
uint16[] live                 # indices of the robots scored at this step (ascending)
