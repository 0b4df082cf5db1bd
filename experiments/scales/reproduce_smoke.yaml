# experiments/reproduce.py --scale smoke: the whole pipeline end to end, as fast as it goes, to show it works.
# The tiny model (finetune_tiny.yaml), three trajectories per domain at 64x48, 6 optimiser steps per run,
# 20 offline sequences per dataset, one short trial per closed-loop scenario. Its numbers mean nothing.
# Cost: a few minutes on a 2-core CPU, mostly tracing and compiling the five training runs (see the report's
#       timings.json); a rerun with the same --out skips every finished stage.
seed: 0
# LLVM without optimisation: halves XLA's compile time on CPU (jit of the tiny model's init: 144 s against 269 s
# on a loaded 2-core machine), and a few steps of the tiny model run fast enough unoptimised.
xla_flags: --xla_backend_optimization_level=0
image_size: [64, 48]          # camera frames (width, height) of the datasets and of the closed-loop episodes
trajectories:                 # demonstrations generated per domain (80% train, 20% test)
  pretrain: 3
  office: 3
pretrain:
  config: finetune_tiny.yaml  # with method nomad_ft from a random initialisation = NoMaD pre-training
  overrides: [max_steps=6, print_log_freq=3, image_log_freq=0, eval_freq=0, eval_every_steps=0,
              checkpoint.save_every_steps=1000]
finetune:                     # one protocol for every method
  config: finetune_tiny.yaml
  overrides: [max_steps=6, print_log_freq=3, image_log_freq=0, eval_freq=0, eval_every_steps=0,
              checkpoint.save_every_steps=1000]
offline:
  sequences: 20               # per dataset (the paper: 100)
  num_samples: 1
  batch_size: 20
  ndtw_threshold_m: 0.5
diversity:
  samples: 20
figure5:
  sequences: 3                # office test sequences shown
closed_loop:
  trials: 1
  max_steps: 6                # policy steps per trial (the references too: their rows mean nothing here)
  learned_localization: false # the second Table I (the distance head localises): small and full only
models:  # `--model vint|gnm`: overrides added to both training configs: the model's preset, its public alpha,
         # and no distance-head bias initialisation (NoMaD's head only)
  vint: [model=vint_tiny, dist_head_init=null, alpha=0.5]
  gnm: [model=gnm_tiny, dist_head_init=null, alpha=0.5]
