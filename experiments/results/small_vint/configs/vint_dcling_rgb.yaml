method: vint_dcling_rgb
datasets:
  sim_office:
    name: sim_office
    data_folder: experiments/results/small_vint/data/office/sim_office
    train: experiments/results/small_vint/data/office/splits/train
    test: experiments/results/small_vint/data/office/splits/test
    metric_waypoint_spacing: 0.15
    end_slack: 0
    waypoint_spacing: 1
    goals_per_obs: 1
    negative_mining: true
    weight: 1.0
  sim_pretrain_open:
    name: sim_pretrain_open
    data_folder: experiments/results/small_vint/data/pretrain-open/sim_pretrain_open
    train: null
    test: experiments/results/small_vint/data/pretrain-open/splits/test
    metric_waypoint_spacing: 0.15
    end_slack: 0
    waypoint_spacing: 1
    goals_per_obs: 1
    negative_mining: true
    weight: 1.0
  sim_pretrain_corridor:
    name: sim_pretrain_corridor
    data_folder: experiments/results/small_vint/data/pretrain-corridor/sim_pretrain_corridor
    train: null
    test: experiments/results/small_vint/data/pretrain-corridor/splits/test
    metric_waypoint_spacing: 0.15
    end_slack: 0
    waypoint_spacing: 1
    goals_per_obs: 1
    negative_mining: true
    weight: 1.0
  sim_pretrain_cluttered:
    name: sim_pretrain_cluttered
    data_folder: experiments/results/small_vint/data/pretrain-cluttered/sim_pretrain_cluttered
    train: null
    test: experiments/results/small_vint/data/pretrain-cluttered/splits/test
    metric_waypoint_spacing: 0.15
    end_slack: 0
    waypoint_spacing: 1
    goals_per_obs: 1
    negative_mining: true
    weight: 1.0
  sim_pretrain_crowd:
    name: sim_pretrain_crowd
    data_folder: experiments/results/small_vint/data/pretrain-crowd/sim_pretrain_crowd
    train: null
    test: experiments/results/small_vint/data/pretrain-crowd/splits/test
    metric_waypoint_spacing: 0.15
    end_slack: 0
    waypoint_spacing: 1
    goals_per_obs: 1
    negative_mining: true
    weight: 1.0
data_config: experiments/results/small_vint/data/office/data_config.yaml
run_name: vint_dcling_rgb
seed: 0
batch_size: 32
epochs: 30
max_steps: 600
num_workers: 0
lr: 0.00025
optimizer: adamw
weight_decay: 0.01
scheduler: cosine
final_lr: 0.0
warmup: true
warmup_epochs: 1.0
clipping: false
max_norm: 1.0
global_clip_norm: null
goal_mask_prob: 0.5
alpha: 0.5
normalize: true
distance:
  min_dist_cat: 0
  max_dist_cat: 20
action:
  min_dist_cat: 3
  max_dist_cat: 20
max_depth_m: 10.0
model:
  context_size: 5
  len_traj_pred: 5
  learn_angle: true
  image_size:
  - 85
  - 64
  obs_encoding_size: 128
  mha_num_attention_heads: 4
  mha_num_attention_layers: 2
  mha_ff_dim_factor: 4
  width_mult: 0.5
  depth_mult: 0.5
print_log_freq: 50
image_log_freq: 200
num_images_log: 8
eval_freq: 1
eval_every_steps: 200
eval_fraction: 0.25
eval_max_batches: 4
checkpoint:
  save_every_steps: 200
  keep: 3
dist_head_init: null
