# Example ROS 2 params file for dual_coordinator (the primal-dual re-weighting of the fields).
#
#   python -m dual_coordinator.node --ros-args --params-file config/dual_coordinator.params.yaml
#
# Every value here is the schema default (world_sim/config.py, which gives each key's source); a
# key left out keeps its default.  Keys are the ROS parameters '<section>.<key>' (nested maps here);
# tests/test_params_examples.py checks that each one is a real parameter of this node with a value
# the schema accepts.
/**:
  ros__parameters:
    # -- this node's own option --------------------------------------------------------------
    state_file: ""              # JSON of the last published update (resumed from on restart), with
                                # dual_summary.json beside it; "" = none

    # -- the run: equal in every node's file -------------------------------------------------
    # The dual checks /world/info and /coverage/costs against these; a node whose values differ
    # drops the messages as config_mismatch.
    robots:
      num_robots: 32
    world:
      size_m: 1024.0
      resolution_m_per_px: 1.0
    fields:
      num_fields: 4
    sensing:
      sensor_window_px: 64
    comm:
      comm_radius_m: 256.0
    dynamics:
      dt_s: 0.5
      max_speed_m_per_s: 1.0    # with r_c, the side of the beacon cells (r_c + 2 v_max dt)
    episode:
      num_steps: 500
    dual:
      formulation: fair         # fair (FMCP) or constrained (CMCP)
      period_steps: 25          # an update after the costs of every T-th step
      objective_field: false
      # the dual step sizes eta (dual only)
      step_size_fair: 0.5
      step_size_constrained: 1.0

    runtime:
      run_id: 0                 # 0 = bind the run id world_sim announces on /world/info
      beacon_mode: cells        # cells: each robot hears its 3 x 3 block of cells; all: one topic
