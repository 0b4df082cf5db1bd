# NoMaD pre-training from scratch on the simulator's pre-training domains, full-size model, nomad.yaml's
# training settings (batch 256, lr 1e-4, AdamW, cosine with 4 warm-up epochs). Every parameter is trained from
# a random initialisation (method nomad_ft without --init). The result is the --init of the full-size
# fine-tuning configs (nomad_ft.yaml, nomad_ef.yaml, dcling.yaml, dcling_rgb.yaml).
#
# Run:  dcling train --config experiments/configs/nomad_pretrain.yaml --workdir runs/nomad_pretrain
# Data:
#   python -c "from dcling_jax.sim.generate import generate_dataset as g; g('pretrain-open', 1000, 0, 'data/sim/pretrain-open')"
#   python -c "from dcling_jax.sim.generate import generate_dataset as g; g('pretrain-corridor', 1000, 0, 'data/sim/pretrain-corridor')"
#   python -c "from dcling_jax.sim.generate import generate_dataset as g; g('pretrain-cluttered', 1000, 0, 'data/sim/pretrain-cluttered')"
#   python -c "from dcling_jax.sim.generate import generate_dataset as g; g('pretrain-crowd', 1000, 0, 'data/sim/pretrain-crowd')"
# Cost: about 44 s per step at batch 256 on a 2-core CPU (see nomad_ft.yaml): an accelerator job.
method: nomad_ft
run_name: nomad_pretrain
seed: 0
batch_size: 256
epochs: 100
num_workers: 8
lr: 1.0e-4
weight_decay: 0.01
scheduler: cosine
warmup: true
warmup_epochs: 4
clipping: false
goal_mask_prob: 0.5
alpha: 1.0e-4
model:                       # the public NoMaD architecture (nomad.yaml)
  encoding_size: 256
  context_size: 3
  width_mult: 1.0
  depth_mult: 1.0
  mha_num_attention_heads: 4
  mha_num_attention_layers: 4
  mha_ff_dim_factor: 4
  down_dims: [64, 128, 256]
  diffusion_step_embed_dim: 256
  len_traj_pred: 8
  num_diffusion_iters: 10
  image_size: [96, 96]       # width, height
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
print_log_freq: 100          # steps
image_log_freq: 1000         # steps
num_images_log: 8
eval_freq: 1                 # epochs
eval_fraction: 0.25          # of each test split's batches, as the reference
checkpoint:
  save_every_steps: 500
  keep: 3
