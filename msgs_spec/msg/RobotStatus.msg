# A robot node's readiness, published transient-local on /swarm/status once its endpoints matched.
std_msgs/Header header        # stamp = publish time
uint64 run_id                 # run identity drawn by the launcher, announced on /world/info; other ids are dropped
string robot                  # robot namespace, e.g. robot_3
uint16 robot_id               # robot index i
bool ready                    # true: subscriptions matched, initial lambda received
string controller             # "lpac" or "dcvt"
