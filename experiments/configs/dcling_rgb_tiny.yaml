# D-CLING RGB-only ablation: as dcling, but the trainable copy sees RGB only (3 channels).
# Tiny smoke variant: a very small model, batch 4, 4 optimiser steps, a checkpoint and an evaluation every
# 2 steps. For tests and for trying the command; it learns nothing useful.
#
# Run:  dcling train --config experiments/configs/dcling_rgb_tiny.yaml --workdir runs/dcling_rgb_tiny
# Data: the synthetic three-trajectory dataset with depth:
#   python -c "from dcling_jax.data.synthetic import write_synthetic_dataset as w; w('runs/tiny_data')"
#       (tests write it elsewhere and override the paths, e.g. datasets.synthetic.data_folder=DIR).
# Cost: seconds on a 2-core CPU after compilation.
method: dcling_rgb
run_name: dcling_rgb_tiny
seed: 0
batch_size: 4
max_steps: 4
num_workers: 0
lr: 1.0e-3
warmup: false
model:                       # a very small model, only to exercise the code
  encoding_size: 64          # distance head 64 -> 16 -> 4 -> 1
  context_size: 3
  width_mult: 0.25
  depth_mult: 0.25
  mha_num_attention_heads: 2
  mha_num_attention_layers: 1
  mha_ff_dim_factor: 2
  down_dims: [16, 32]
  diffusion_step_embed_dim: 32
  len_traj_pred: 8
  num_diffusion_iters: 10
  image_size: [32, 32]       # width, height
datasets:
  synthetic:
    data_folder: runs/tiny_data/data
    train: runs/tiny_data/splits/train
    test: runs/tiny_data/splits/test
    metric_waypoint_spacing: 0.25
print_log_freq: 1            # steps
image_log_freq: 2            # steps
num_images_log: 2
eval_every_steps: 2
eval_fraction: 1.0
eval_max_batches: 1
checkpoint:
  save_every_steps: 2
  keep: 2
