# Parameters of the recog_ros predictor node, every one with its default.
# Written by `recog params --out config/predictor.param.yaml` from
# recog_ros/predictor/parameters.py; test/predictor/test_parameters.py keeps the
# two equal.
# Use: predictor --ros-args --params-file config/predictor.param.yaml
/**:
  ros__parameters:
    checkpoint: ""                                  # model checkpoint file, or a packaged model's file name (recog_gh_gru_gat_d4_th30_tf50.pt: one path); empty = the packaged six-mode GH model (read-only)
    no_map_checkpoint: ""                           # model used while no map is loaded (a GR or R checkpoint); empty = the packaged GR model of the main model's number of modes; 'none' = the main model on an empty map (read-only)
    rate_hz: 10.0                                   # ticks per second (sim time when use_sim_time is true) [0.5, 50.0] (read-only)
    neighbour_radius_m: 0.0                         # neighbours within this distance join a target's graph; 0 = the checkpoint's radius (the one its training graphs had) [0.0, 100.0]
    history_timeout_s: 1.0                          # forget objects unseen for this long, by message stamps [0.1, 30.0]
    min_history_steps: 10                           # 0.1 s steps of history a target needs for the model; fewer get the fallback [1, 100]
    fallback: constant_velocity                     # for targets the model does not cover: constant_velocity | none
    device: cpu                                     # torch device: cpu | cuda (read-only)
    engine: auto                                    # inference engine of the model's encoders and decoder; auto = torch with the compiled kernels (docs/benchmarks.md); one that cannot run here falls back to torch: auto | torch | reference | openvino | onnxruntime | torch_compile (read-only)
    max_targets: 0                                  # model targets per tick, most recently updated first; 0 = all [0, 10000]
    target_agent_types: ["car"]                     # agent types that are predicted (the part of child_frame_id before the id)
    map_file: ""                                    # Lanelet2 OSM to rasterize instead of waiting for /map (read-only)
    map_frame: map                                  # the only accepted input frame_id (read-only)
    inference_threads: 0                            # CPU threads running the model, one shard of the targets each; 0 = one per core, at most 4 [0, 256] (read-only)
    input_timeout_s: 1.0                            # no input for this long (steady time): diagnostics WARN [0.1, 600.0]
    future_tolerance_s: 0.5                         # stamps further ahead of the node clock are dropped [0.0, 60.0]
    max_abs_position_m: 10000000.0                  # positions beyond +- this in map are dropped [1.0, 1000000000.0]
    max_speed_mps: 100.0                            # speeds above this are dropped [1.0, 1000.0]
    model_guard: true                               # publish constant velocity while the model's realized ADE is worse than constant velocity's by guard_margin (the model runs on in the shadow)
    model_choice: true                              # with a map, publish whichever of the map model and the no-map model did better live, both scored on the same predictions (the other runs in the shadow on a fifth of the targets); with adaptation on the map model learns and is judged against the no-map model as it improves
    model_choice_window: 2000                       # paired predictions of the published and the shadow model in the choice's rolling window; a switch needs a full one [10, 1000000]
    guard_margin: 0.1                               # how much worse (a fraction of constant velocity's ADE) engages the guard; it releases once the model is better again [0.0, 10.0]
    score_window: 500                               # scored predictions in the rolling realized ADE of diagnostics and of the model guard [10, 100000]
    adaptation: true                                # learn the site's traffic (on by default): a worker process at the lowest priority fine-tunes the model on the node's own realized futures and swaps in a candidate only when it beats the live model on the newest samples (docs/interface.md); false at start-up: the configured checkpoint, nothing read or written in adaptation_dir; false at run time: the worker stops and what was learnt stays live
    adaptation_dir: $ROS_HOME/recog_ros/adaptation  # where the sites' samples, maps and accepted models and the priors are kept ($ROS_HOME: the environment's, else ~/.ros); one that cannot be written leaves the node serving frozen (read-only)
    adaptation_disk_mb: 2048                        # disk bound of adaptation_dir across all sites: rolled-back models, then other sites' samples, least recently used first, then their older models and old priors go first [64, 1048576] (read-only)
    adaptation_memory_mb: 256                       # memory cap of the adaptation sample store; the oldest samples are evicted first [16, 65536] (read-only)
    adaptation_margin: 0.02                         # how much better (a fraction of the live model's validation ADE) a candidate must be to go live [0.0, 0.5] (read-only)
    adaptation_reference_share: 1.0                 # how much worse (a fraction) than the configured checkpoint a candidate may be on the packaged reference set [0.0, 10.0] (read-only)
    adaptation_min_samples: 300                     # samples stored before the first round [16, 1000000] (read-only)
    adaptation_round_growth: 0.25                   # a new round once the store grew by this share of its size at the last round [0.0, 100.0] (read-only)
    adaptation_watch_predictions: 300               # after a swap, predictions of the new model and of the one it replaced scored on the same targets before the swap is kept or rolled back (by adaptation_margin) [10, 100000] (read-only)
    adaptation_round_passes: 2.0                    # passes over the training samples per round (at most 1000 batches of 64) [0.05, 100.0] (read-only)
    modes_max: 6                                    # the most modes per object on ~/predictions/modes, most likely first [1, 64]
    modes_probability_floor: 0.05                   # modes less likely than this are not sent on ~/predictions/modes (the most likely always is); the sent keep their calibrated probabilities, so an object's may sum to less than 1 [0.0, 1.0]
    modes_point_stride: 5                           # ~/predictions/modes carries every n-th point of a mode (0.1 s x n apart) and always its first and last; each point's step field keeps its time [1, 100]
    max_map_cells: 50000000                         # maps with more cells are refused (a float32 raster of this many cells is 200 MB) [1, 1000000000]
