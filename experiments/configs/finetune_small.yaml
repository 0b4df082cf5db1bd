# Fine-tuning protocol, small CPU size: one file for every method (the method comes from the command line).
# The small model (reduced encoders: width 0.5, depth 0.5, 64x64 images), batch 32; otherwise the paper's
# fine-tuning settings (30 epochs, lr 2.5e-5, AdamW, cosine with warm-up). experiments/reproduce.py --scale small
# shortens the run and raises the learning rate (experiments/scales/reproduce_small.yaml says why).
#
# Run:  dcling train --config experiments/configs/finetune_small.yaml --method dcling \
#           --init runs/pretrain_small/checkpoints
#       (--init: the small NoMaD pre-trained with pretrain_small.yaml; the architecture must match.)
# Data: RGB-D from the simulator:
#   dcling sim generate --domain pretrain-open --trajectories 100 --seed 0 --out data/sim/pretrain-open
#   dcling sim generate --domain pretrain-corridor --trajectories 100 --seed 1000 --out data/sim/pretrain-corridor
#   dcling sim generate --domain pretrain-cluttered --trajectories 100 --seed 2000 --out data/sim/pretrain-cluttered
#   dcling sim generate --domain pretrain-crowd --trajectories 100 --seed 3000 --out data/sim/pretrain-crowd
#   dcling sim generate --domain office --trajectories 100 --seed 4000 --out data/sim/office
# Cost: roughly 0.6-1 s per step on a 2-core CPU (D-CLING about 1.2x that); 100 office trajectories give a few
#       thousand samples, so about 100 steps per epoch and on the order of an hour for the 30 epochs.
seed: 0
batch_size: 32
epochs: 30
num_workers: 2
lr: 2.5e-5
weight_decay: 0.01
scheduler: cosine
warmup: true
warmup_epochs: 1
clipping: false
goal_mask_prob: 0.5
alpha: 1.0e-4
max_depth_m: 10.0
model: small                 # MODEL_PRESETS in dcling_jax/models/config.py; must match the --init checkpoint
datasets:                    # train on the office domain; the pre-training domains are test-only (forgetting)
  sim_office:
    data_folder: data/sim/office/sim_office
    train: data/sim/office/splits/train
    test: data/sim/office/splits/test
    metric_waypoint_spacing: 0.15   # the simulator's 0.45 m/s at 3 Hz
    end_slack: 0
  sim_pretrain_open:
    data_folder: data/sim/pretrain-open/sim_pretrain_open
    test: data/sim/pretrain-open/splits/test
    metric_waypoint_spacing: 0.15   # the simulator's 0.45 m/s at 3 Hz
    end_slack: 0
  sim_pretrain_corridor:
    data_folder: data/sim/pretrain-corridor/sim_pretrain_corridor
    test: data/sim/pretrain-corridor/splits/test
    metric_waypoint_spacing: 0.15   # the simulator's 0.45 m/s at 3 Hz
    end_slack: 0
  sim_pretrain_cluttered:
    data_folder: data/sim/pretrain-cluttered/sim_pretrain_cluttered
    test: data/sim/pretrain-cluttered/splits/test
    metric_waypoint_spacing: 0.15   # the simulator's 0.45 m/s at 3 Hz
    end_slack: 0
  sim_pretrain_crowd:
    data_folder: data/sim/pretrain-crowd/sim_pretrain_crowd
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
