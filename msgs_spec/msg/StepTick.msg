# Start of a simulation step, published by world_sim before that step's poses and observations.
std_msgs/Header header        # stamp = simulation time of the step (step * dt) [s]
uint64 run_id                 # run identity drawn by the launcher, announced on /world/info; other ids are dropped
uint32 step                   # simulation/control step index t
uint32 num_steps              # episode length S: the state at step S is the last, no action follows
uint16[] live                 # indices of the robots alive at this step (ascending)
bool lockstep                 # true: world_sim waits for every live robot's command for this step
uint32[] cells                # beacon cell of each live robot (same order as live); empty: one beacon topic
