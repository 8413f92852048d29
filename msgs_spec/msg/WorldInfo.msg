# Static facts of one episode, published once by world_sim (transient-local: late joiners get it).
std_msgs/Header header        # stamp = publish time
uint64 run_id                 # run identity drawn by the launcher, announced on /world/info; other ids are dropped
uint64 seed                   # environment seed (fields, starts, thresholds)
string formulation            # "fair" or "constrained"
uint16 num_robots             # N
uint16 num_fields             # M
float64 size_m                # world side [m]
float64 resolution_m_per_px   # map resolution [m/px]
float64 comm_radius_m         # communication radius r_c [m]
float64 dt_s                  # control period [s]
float64 cost_ref_m2           # J_ref = mean_m J_m(0) [m^2]; published costs are J_m / J_ref
float64[] thresholds          # constrained coverage alpha_m (normalised cost units); empty for fair
