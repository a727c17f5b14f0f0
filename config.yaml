# PAMAE replication: one file for every hyper-parameter, validated against
# workflow/schemas/config.schema.yaml (unknown keys and wrong types stop the run).
# Pick a scale with `--config scale=NAME`; scales change sizes and counts only, never code paths.

scale: cpu

tasks: [table_cleaning, drawer_cycle, lid_open, shelf_insert, cup_upright]

# Demo seeds start at data.demo_seed_start; evaluation seeds start at eval_seed_start (disjoint).
eval_seed_start: 1000000

# Rule-based phase labels (paper Sec. III-C), in robosuite units: g_t in [0, 1] (1 open),
# v_t = eef displacement per control step in metres.
phase_labels:
  delta_g: 0.02    # gripper closing: g_t - g_{t-1} < -delta_g marks contact onset t_c
  delta_v: 0.003   # transport: eef moves more than this per step ...
  delta_c: 0.85    # ... with the gripper closed (g_t below this)

scales:
  smoke:
    data:
      demos_per_task: 2
      demo_seed_start: 0
      max_attempts_factor: 3
      image_size: 32
  cpu:
    data:
      demos_per_task: 60
      demo_seed_start: 0
      max_attempts_factor: 2
      image_size: 84
  paper:
    data:
      demos_per_task: 200
      demo_seed_start: 0
      max_attempts_factor: 2
      image_size: 256
