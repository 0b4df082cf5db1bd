# experiments/reproduce.py --scale small: enough data and steps for the methods to learn, on a 2-core CPU.
# The small model preset (EfficientNet-B0 at width 0.5 and depth 0.5, 64x64 inputs, a 2-layer transformer of
# width 128), 40 trajectories per pre-training domain and 60 in the office at 96x72, pre-training for 1500 steps
# and each fine-tuning for 600 steps at batch 32, the paper's 100 offline sequences per dataset, 10 trials per
# closed-loop scenario and model. The learning rates are raised for the short runs (pre-training 5e-4 instead of
# 1e-4, fine-tuning 2.5e-4 instead of the paper's 2.5e-5, the same for all four methods): at the paper's rates 600
# steps move the fine-tuned weights by at most about 0.015 each, too little for any method to learn the office.
# Pre-training starts the distance head's hidden biases at 3.0 and its output at the label mean 10.0
# (dist_head_init) instead of zero: with zero biases the small head's 8-unit ReLU layer is dead by step 150 and
# never recovers (BENCHMARKS.md, issue 13). The loss stays the paper's (alpha 1e-4, goal masking 0.5).
# Cost: 1 h 25 min on a 2-core CPU (2026-12-20: data 1 min, pre-training 16, fine-tuning 40, offline 2, closed
#       loop 26.5 for 470 trials). Results and discussion in experiments/RESULTS.md.
seed: 0
image_size: [96, 72]
trajectories:
  pretrain: 40
  office: 60
pretrain:
  config: pretrain_small.yaml
  overrides: [max_steps=1500, lr=5.0e-4, num_workers=0, eval_every_steps=500, eval_max_batches=4, image_log_freq=500,
              checkpoint.save_every_steps=250, dist_head_init.hidden_bias=3.0, dist_head_init.output_bias=10.0]
finetune:
  config: finetune_small.yaml
  overrides: [max_steps=600, lr=2.5e-4, num_workers=0, eval_every_steps=200, eval_max_batches=4, image_log_freq=200,
              checkpoint.save_every_steps=200]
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
  trials: 10                  # per scenario and model: success rates with 95 % Wilson intervals
  max_steps: null             # the scenario's own time limit
  learned_localization: true  # also Table I with each model's distance head localising (table1_learned)
models:  # `--model vint|gnm`: overrides added to both training configs: the model's preset, its public alpha,
         # and no distance-head bias initialisation (NoMaD's head only)
  vint: [model=vint_small, dist_head_init=null, alpha=0.5]
  gnm: [model=gnm_small, dist_head_init=null, alpha=0.5]
