# Dual variables (lambda) broadcast by the dual coordinator to weight the per-field objectives.
std_msgs/Header header        # stamp = publish time
uint64 run_id                 # run identity drawn by the launcher, announced on /world/info; other ids are dropped
uint32 valid_from_step        # first step at which these lambdas hold
string formulation            # "fair" or "constrained"
float64[] lambdas             # one dual weight per field (unitless, >= 0)
float64[] slack               # per-field constraint slack (normalised cost units)
uint32 update_index           # dual update counter (monotonic)
