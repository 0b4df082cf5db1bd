# NoMaD pre-training from scratch on the simulator's pre-training domains, full-size model, nomad.yaml's
# training settings (batch 256, lr 1e-4, AdamW, cosine with 4 warm-up epochs). Every parameter is trained from
# a random initialisation (method nomad_ft without --init). The result is the --init of finetune.yaml.
#
# Run:  dcling train --config experiments/configs/pretrain.yaml --workdir runs/pretrain
# Data:
#   dcling sim generate --domain pretrain-open --trajectories 1000 --seed 0 --out data/sim/pretrain-open
#   dcling sim generate --domain pretrain-corridor --trajectories 1000 --seed 1000 --out data/sim/pretrain-corridor
#   dcling sim generate --domain pretrain-cluttered --trajectories 1000 --seed 2000 --out data/sim/pretrain-cluttered
#   dcling sim generate --domain pretrain-crowd --trajectories 1000 --seed 3000 --out data/sim/pretrain-crowd
# Cost: about 44 s per step at batch 256 on a 2-core CPU (see finetune.yaml): an accelerator job.
method: nomad_ft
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
model: nomad                 # MODEL_PRESETS in dcling_jax/models/config.py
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
