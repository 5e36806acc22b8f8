# Parameters of the recog_ros predictor node (DESIGN.md section 4).
# Use: predictor --ros-args --params-file config/predictor.param.yaml
#      ros2 run recog_ros predictor --ros-args --params-file $(ros2 pkg prefix recog_ros)/share/recog_ros/config/predictor.param.yaml
/**:
  ros__parameters:
    checkpoint: ""                 # empty: the packaged GH/GRU/GAT/d4 model (Th = 30, Tf = 50)
    rate_hz: 10.0                  # ticks per second (sim time when use_sim_time is true)
    neighbour_radius_m: 20.0       # neighbours within this distance join a target's graph
    history_timeout_s: 1.0         # forget objects unseen for this long, by message stamps
    min_history_steps: 10          # fewer 0.1 s steps of history: the fallback predicts
    fallback: constant_velocity    # constant_velocity | none
    device: cpu                    # cpu | cuda
    max_targets: 0                 # model targets per tick (most recently updated first); 0 = all
    target_agent_types: ["car"]    # agent types predicted (child_frame_id = <agent_type>/<track_id>)
    map_file: ""                   # Lanelet2 OSM to rasterize instead of subscribing to /map
    map_frame: map                 # the only accepted input frame_id
    inference_threads: 0           # CPU threads running the model, one shard of the targets each; 0 = one per core, at most 4
