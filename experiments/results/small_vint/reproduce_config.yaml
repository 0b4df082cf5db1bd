scale: small
init: null
config:
  seed: 0
  image_size:
  - 96
  - 72
  trajectories:
    pretrain: 40
    office: 60
  pretrain:
    config: pretrain_small.yaml
    overrides:
    - max_steps=1500
    - lr=5.0e-4
    - num_workers=0
    - eval_every_steps=500
    - eval_max_batches=4
    - image_log_freq=500
    - checkpoint.save_every_steps=250
    - dist_head_init.hidden_bias=3.0
    - dist_head_init.output_bias=10.0
  finetune:
    config: finetune_small.yaml
    overrides:
    - max_steps=600
    - lr=2.5e-4
    - num_workers=0
    - eval_every_steps=200
    - eval_max_batches=4
    - image_log_freq=200
    - checkpoint.save_every_steps=200
  offline:
    sequences: 100
    num_samples: 1
    batch_size: 20
    ndtw_threshold_m: 0.5
  diversity:
    samples: 20
  figure5:
    sequences: 4
  closed_loop:
    trials: 10
    max_steps: null
    learned_localization: false
  models:
    vint:
    - model=vint_small
    - dist_head_init=null
    - alpha=0.5
    gnm:
    - model=gnm_small
    - dist_head_init=null
    - alpha=0.5
model: vint
