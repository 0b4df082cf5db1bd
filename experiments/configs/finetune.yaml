# Fine-tuning protocol, full size: one file for every method (the method comes from the command line).
# The public NoMaD architecture and the paper's fine-tuning settings: 30 epochs, batch 256, lr 2.5e-5, AdamW, cosine
# with warm-up; train on the office domain, the pre-training domains test-only (forgetting).
#
# Run:  dcling train --config experiments/configs/finetune.yaml --method dcling --init CKPT
#       (--method: nomad_ft, nomad_ef, dcling, dcling_rgb or dcling_zd; the work directory defaults to
#       runs/finetune_<method>.) CKPT: the public nomad.pth (or its converted checkpoint), or the full-size simulator
#       pre-training (runs/pretrain). Re-running the same command resumes from the newest checkpoint.
# Data: RGB-D from the simulator, one folder per domain:
#   dcling sim generate --domain pretrain-open --trajectories 200 --seed 0 --out data/sim/pretrain-open
#   dcling sim generate --domain pretrain-corridor --trajectories 200 --seed 1000 --out data/sim/pretrain-corridor
#   dcling sim generate --domain pretrain-cluttered --trajectories 200 --seed 2000 --out data/sim/pretrain-cluttered
#   dcling sim generate --domain pretrain-crowd --trajectories 200 --seed 3000 --out data/sim/pretrain-crowd
#   dcling sim generate --domain office --trajectories 200 --seed 4000 --out data/sim/office
#       For your own robot, point the office block at your dataset; when --init is the public nomad.pth,
#       replace the test-only blocks with the public pre-training datasets (recon, go_stanford, ...) to measure
#       forgetting on the data NoMaD was trained on.
# Cost: about 44 s per step at batch 256 on a 2-core CPU (the public PyTorch step, 5.47 s at batch 32, scaled
#       linearly), so run it on an accelerator; steps = 30 epochs x (training samples / 256).
seed: 0
batch_size: 256
epochs: 30
num_workers: 8
lr: 2.5e-5
optimizer: adamw
weight_decay: 0.01           # torch.optim.AdamW's default, as the reference
scheduler: cosine
final_lr: 0.0
warmup: true
warmup_epochs: 4             # nomad.yaml's value; the paper does not state one
clipping: false
max_norm: 1.0
goal_mask_prob: 0.5
alpha: 1.0e-4
max_depth_m: 10.0
distance:
  min_dist_cat: 0
  max_dist_cat: 20
action:
  min_dist_cat: 3
  max_dist_cat: 20
model: nomad                 # MODEL_PRESETS in dcling_jax/models/config.py; must match the --init checkpoint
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
print_log_freq: 100          # steps
image_log_freq: 1000         # steps
num_images_log: 8
eval_freq: 1                 # epochs
eval_fraction: 0.25          # of each test split's batches, as the reference
checkpoint:
  save_every_steps: 500
  keep: 3
