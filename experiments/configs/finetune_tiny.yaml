# Fine-tuning protocol, tiny: one file for every method (the method comes from the command line). A very
# small model, batch 4, 4 optimiser steps, a checkpoint and an evaluation every 2 steps. For tests, the smoke
# scale and trying the command; it learns nothing useful.
#
# Run:  dcling train --config experiments/configs/finetune_tiny.yaml --method nomad_ft
# Data: the synthetic three-trajectory dataset with depth, which the tests write elsewhere and point at with
#       --set datasets.synthetic.data_folder=DIR (and .train, .test).
# Cost: seconds on a 2-core CPU after compilation.
seed: 0
batch_size: 4
max_steps: 4
num_workers: 0
lr: 1.0e-3
warmup: false
model: tiny                  # MODEL_PRESETS in dcling_jax/models/config.py; must match the --init checkpoint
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
