# NoMaD pre-training from scratch on the simulator's pre-training domains, small CPU model (the architecture of
# the *_small.yaml fine-tuning configs), batch 32, lr 1e-4, AdamW, cosine with 1 warm-up epoch. Every parameter
# is trained from a random initialisation (method nomad_ft without --init).
#
# Run:  dcling train --config experiments/configs/nomad_pretrain_small.yaml --workdir runs/nomad_pretrain_small
# Data:
#   python -c "from dcling_jax.sim.generate import generate_dataset as g; g('pretrain-open', 100, 0, 'data/sim/pretrain-open')"
#   python -c "from dcling_jax.sim.generate import generate_dataset as g; g('pretrain-corridor', 100, 0, 'data/sim/pretrain-corridor')"
#   python -c "from dcling_jax.sim.generate import generate_dataset as g; g('pretrain-cluttered', 100, 0, 'data/sim/pretrain-cluttered')"
#   python -c "from dcling_jax.sim.generate import generate_dataset as g; g('pretrain-crowd', 100, 0, 'data/sim/pretrain-crowd')"
# Cost: roughly 0.5 s per step on a 2-core CPU (estimate, see nomad_ft_small.yaml); 400 trajectories give
#       some 15k samples, about 500 steps per epoch, so the 20 epochs take on the order of a CPU-day.
#       Lower epochs (or set max_steps) for a quicker, weaker model.
method: nomad_ft
run_name: nomad_pretrain_small
seed: 0
batch_size: 32
epochs: 20
num_workers: 2
lr: 1.0e-4
weight_decay: 0.01
scheduler: cosine
warmup: true
warmup_epochs: 1
clipping: false
goal_mask_prob: 0.5
alpha: 1.0e-4
model:                       # reduced encoders for CPU; must match the checkpoint given to --init
  encoding_size: 128
  context_size: 3
  width_mult: 0.5
  depth_mult: 0.5
  mha_num_attention_heads: 4
  mha_num_attention_layers: 2
  mha_ff_dim_factor: 4
  down_dims: [32, 64, 128]
  diffusion_step_embed_dim: 128
  len_traj_pred: 8
  num_diffusion_iters: 10
  image_size: [64, 64]       # width, height
datasets:                    # the four pre-training domains; office is held out for fine-tuning
  sim_pretrain_open:
    data_folder: data/sim/pretrain-open/sim_pretrain_open
    train: data/sim/pretrain-open/splits/train
    test: data/sim/pretrain-open/splits/test
    metric_waypoint_spacing: 0.15   # the simulator's 0.45 m/s at 3 Hz
    end_slack: 0
  sim_pretrain_corridor:
    data_folder: data/sim/pretrain-corridor/sim_pretrain_corridor
    train: data/sim/pretrain-corridor/splits/train
    test: data/sim/pretrain-corridor/splits/test
    metric_waypoint_spacing: 0.15   # the simulator's 0.45 m/s at 3 Hz
    end_slack: 0
  sim_pretrain_cluttered:
    data_folder: data/sim/pretrain-cluttered/sim_pretrain_cluttered
    train: data/sim/pretrain-cluttered/splits/train
    test: data/sim/pretrain-cluttered/splits/test
    metric_waypoint_spacing: 0.15   # the simulator's 0.45 m/s at 3 Hz
    end_slack: 0
  sim_pretrain_crowd:
    data_folder: data/sim/pretrain-crowd/sim_pretrain_crowd
    train: data/sim/pretrain-crowd/splits/train
    test: data/sim/pretrain-crowd/splits/test
    metric_waypoint_spacing: 0.15   # the simulator's 0.45 m/s at 3 Hz
    end_slack: 0
print_log_freq: 50           # steps
image_log_freq: 500          # steps
num_images_log: 8
eval_freq: 1                 # epochs
eval_fraction: 0.25
eval_max_batches: 20
checkpoint:
  save_every_steps: 250
  keep: 3
