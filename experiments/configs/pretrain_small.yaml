# NoMaD pre-training from scratch on the simulator's pre-training domains, small CPU model (the architecture of
# finetune_small.yaml), batch 32, lr 1e-4, AdamW, cosine with 1 warm-up epoch. Every parameter is trained from a
# random initialisation (method nomad_ft without --init).
#
# Run:  dcling train --config experiments/configs/pretrain_small.yaml --workdir runs/pretrain_small
# Data:
#   dcling sim generate --domain pretrain-open --trajectories 100 --seed 0 --out data/sim/pretrain-open
#   dcling sim generate --domain pretrain-corridor --trajectories 100 --seed 1000 --out data/sim/pretrain-corridor
#   dcling sim generate --domain pretrain-cluttered --trajectories 100 --seed 2000 --out data/sim/pretrain-cluttered
#   dcling sim generate --domain pretrain-crowd --trajectories 100 --seed 3000 --out data/sim/pretrain-crowd
# Cost: 0.6-1 s per step on a 2-core CPU; 400 trajectories give some 25k samples, about 800 steps per epoch, so
#       the 20 epochs take on the order of a CPU-day. Lower epochs (or set max_steps) for a quicker, weaker model.
method: nomad_ft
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
model: small                 # MODEL_PRESETS in dcling_jax/models/config.py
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
