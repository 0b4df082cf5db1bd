# D-CLING: frozen NoMaD plus a trainable RGB-D copy joined by zero-initialised projections.
# Small CPU variant of dcling.yaml: reduced encoders (width 0.5, depth 0.5, 64x64 images), batch 32;
# otherwise the paper's fine-tuning settings (30 epochs, lr 2.5e-5, AdamW, cosine with warm-up).
#
# Run:  dcling train --config experiments/configs/dcling_small.yaml \
#           --init runs/nomad_pretrain_small/checkpoints --workdir runs/dcling_small
#       (--init: the small NoMaD pre-trained with nomad_pretrain_small.yaml; the architecture must match).
# Data: RGB-D from the simulator:
#   python -c "from dcling_jax.sim.generate import generate_dataset as g; g('office', 100, 0, 'data/sim/office')"
#   python -c "from dcling_jax.sim.generate import generate_dataset as g; g('pretrain-open', 100, 0, 'data/sim/pretrain-open')"
#   python -c "from dcling_jax.sim.generate import generate_dataset as g; g('pretrain-corridor', 100, 0, 'data/sim/pretrain-corridor')"
#   python -c "from dcling_jax.sim.generate import generate_dataset as g; g('pretrain-cluttered', 100, 0, 'data/sim/pretrain-cluttered')"
#   python -c "from dcling_jax.sim.generate import generate_dataset as g; g('pretrain-crowd', 100, 0, 'data/sim/pretrain-crowd')"
# Cost: roughly 0.5 s per step on a 2-core CPU (an estimate: the full-size step scaled by the encoders'
#       FLOPs); 100 office trajectories give a few thousand samples, so about 100 steps per epoch and on
#       the order of half an hour for the 30 epochs.
method: dcling
run_name: dcling_small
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
