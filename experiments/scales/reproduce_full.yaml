# experiments/reproduce.py --scale full: the paper's model and fine-tuning settings (pretrain.yaml and
# finetune.yaml: batch 256, 30 fine-tuning epochs), 200 trajectories per domain at 160x120, 100
# offline sequences per dataset, 10 trials per closed-loop scenario. An accelerator job; with
# `--init nomad.pth` (the public checkpoint) the pre-training stage is skipped.
# Cost: hours on one GPU; days on a CPU.
seed: 0
image_size: [160, 120]
trajectories:
  pretrain: 200
  office: 200
pretrain:
  config: pretrain.yaml
  overrides: []
finetune:
  config: finetune.yaml
  overrides: []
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
  learned_localization: true
models:  # `--model vint|gnm`: overrides added to both training configs: the model's preset, its public alpha
  vint: [model=vint, alpha=0.5]
  gnm: [model=gnm, alpha=0.5]
