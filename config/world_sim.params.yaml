# Example ROS 2 params file for world_sim (the simulated world: fields, robot positions, stepping).
#
#   python -m world_sim.node --ros-args --params-file config/world_sim.params.yaml
#
# Every value here is the schema default (world_sim/config.py, which gives each key's source); a
# key left out keeps its default.  Keys are the ROS parameters '<section>.<key>' (nested maps here);
# tests/test_params_examples.py checks that each one is a real parameter of this node with a value
# the schema accepts.
/**:
  ros__parameters:
    # -- this node's own option --------------------------------------------------------------
    run_dir: ""                 # folder for world_sim_summary.json (rewritten each step); "" = none

    # -- the run: equal in every node's file -------------------------------------------------
    # Robots and the dual check /world/info, the ticks and observations against these; a node whose
    # values differ drops the messages as config_mismatch.
    robots:
      num_robots: 32
    world:
      size_m: 1024.0            # square side; a whole number of pixels
      resolution_m_per_px: 1.0
    fields:
      num_fields: 4             # M importance density fields
      # how world_sim draws them (world_sim only)
      gaussians_per_field: 8
      sigma_min_m: 40.0
      sigma_max_m: 60.0
      truncation_sigmas: 3.0
      scale_min: 0.05
      scale_max: 1.0
    sensing:
      sensor_window_px: 64      # each robot's observation window
    comm:
      comm_radius_m: 256.0      # announced in /world/info
    dynamics:
      max_speed_m_per_s: 1.0    # commands are clipped to it
      dt_s: 0.5
    episode:
      num_steps: 500
      seed: 0                   # the environment: fields, start positions, thresholds
    dual:
      formulation: fair         # fair or constrained
      period_steps: 25
      objective_field: false
      # constrained coverage: the thresholds alpha_m ~ N(mu, std) world_sim draws and announces
      constraint_mu: 0.5
      constraint_std: 0.1

    # -- how the world steps -----------------------------------------------------------------
    runtime:
      beacon_mode: cells        # cells: each robot hears its 3 x 3 block of cells; all: one topic
      subscription_lead_steps: 3    # GNN subscriptions (and beacon cells) reach r_c + 3 x 2 v_max dt
      lockstep: true            # wait for every live robot's command (bit-exact runs); false = real time
      rate_hz: 2.0              # real-time stepping rate (lockstep false)
      max_rate_hz: 0.0          # lockstep: no faster than this; 0 = as fast as the robots answer
      step_timeout_s: 20.0      # a live robot silent this long in a step is marked dead
      first_step_timeout_s: 120.0
      cmd_vel_type: twist_stamped   # or twist
      # external_robots: [3]    # robots whose pose comes from a real driver on /<ns>/pose; leave it
      #                         # out for none (an empty list has no type in a params file)
      external_timeout_s: 2.0
      record: false             # true: step 0 waits for the bag recorder (launch_swarm.py --record)
      run_id: 0                 # 0 = draw a random run id and announce it on /world/info
