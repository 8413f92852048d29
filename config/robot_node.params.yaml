# Example ROS 2 params file for one robot_node (one robot's computer).
#
#   python -m robot_node.node --ros-args --params-file config/robot_node.params.yaml
#
# Copy it per robot and edit. Every value here is the schema default (world_sim/config.py, which
# gives each key's source); a key left out keeps its default, so only what you change matters.
# Keys are the ROS parameters '<section>.<key>' (nested maps here); tests/test_params_examples.py
# checks that each one is a real parameter of this node with a value the schema accepts.
/**:
  ros__parameters:
    # -- this node's own options -------------------------------------------------------------
    robot_id: 0                 # robot index i: the node runs in namespace /robot_<i>
    controller: dcvt            # dcvt (decentralized CVT) or lpac (the learned policy)
    model_path: ""              # LPAC checkpoint; "" = robot_node/models/lpac_cpu.pt
    run_dir: ""                 # folder for robot_<i>.trace.jsonl, one JSON line per step; "" = no trace

    # -- the run: equal in every node's file -------------------------------------------------
    # Each node checks /world/info, the ticks, observations and dual weights against these; a node
    # whose values differ drops the messages as config_mismatch.
    robots:
      num_robots: 32
    world:
      size_m: 1024.0
      resolution_m_per_px: 1.0
    fields:
      num_fields: 4
    sensing:
      sensor_window_px: 64      # the observation window world_sim sends
      # this robot's own perception (the LPAC checkpoint was built for them)
      local_map_px: 256
      cnn_map_px: 32
      fine_map_px: 0            # > 0: a full-resolution crop as 2 more CNN channels (6-channel model)
    comm:
      comm_radius_m: 256.0      # beacon / GNN range
    dynamics:
      max_speed_m_per_s: 1.0
      dt_s: 0.5
    episode:
      num_steps: 500
    dual:
      formulation: fair         # fair or constrained
      period_steps: 25
      objective_field: false

    # -- the LPAC network (controller lpac): must match the checkpoint -----------------------
    model:
      cnn_layers: 3
      cnn_channels: 32
      cnn_kernel_px: 3
      cnn_feature_dim: 32
      gnn_layers: 5
      gnn_hops: 3
      gnn_hidden_dim: 512
      mlp_hidden_dim: 32
      mlp_layers: 2

    # -- the decentralized CVT (controller dcvt) ----------------------------------------------
    cvt:
      empty_cell_rule: stay     # a cell with no mass: stay, or geometric_centroid (its area centroid)

    # -- how the robot runs ------------------------------------------------------------------
    runtime:
      beacon_mode: cells        # cells: each robot hears its 3 x 3 block of cells; all: one topic
      subscription_lead_steps: 3    # GNN subscriptions (and beacon cells) reach r_c + 3 x 2 v_max dt
      lockstep: true            # world_sim waits for every live robot's command each step
      round_timeout_s: 5.0      # a GNN round gives up on a silent peer after this
      first_round_timeout_s: 120.0
      packet_timeout_s: 5.0
      dual_wait_s: 5.0          # a due dual update not come by then: keep the last weights
      gnn_mode: exact           # exact (L x K rounds per step) or delayed (one packet per step)
      gnn_loss: 0.0             # injected packet loss at the sender (experiments)
      loss_seed: 0
      cmd_vel_type: twist_stamped   # or twist, for a driver that takes plain Twist
      # external_robots: [3]    # robots driven by a real driver on /<ns>/pose; leave it out for
      #                         # none (an empty list has no type in a params file)
      run_id: 0                 # 0 = bind the run id world_sim announces on /world/info
