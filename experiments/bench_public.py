"""Same-run speed and memory against the public PyTorch NoMaD, ViNT or GNM: train step, single-goal inference,
10-node window.

    python experiments/bench_public.py --visualnav PATH/visualnav-transformer --diffusion-policy PATH/diffusion_policy
        [--model nomad] [--torch-python PYTHON] [--methods nomad_ft dcling] [--repeats 5] [--batch 32] [--threads 2]
    python experiments/bench_public.py --visualnav PATH/visualnav-transformer --model vint|gnm [--methods ...] ...

The public side runs from local checkouts of robodhruv/visualnav-transformer (and, for NoMaD,
real-stanford/diffusion_policy) that you pass; nothing of theirs is copied into this project. It needs torch
2.13.0, efficientnet_pytorch 0.7.1, diffusers 0.11.1 (with huggingface_hub below 0.26) and einops, in this Python
or in `--torch-python`, and for GNM torchvision (any version with `models.mobilenetv2`: only its Python modules
are used, so one built for another torch will do):

    pip install torch==2.13.0 efficientnet_pytorch==0.7.1 diffusers==0.11.1 "huggingface_hub<0.26" einops
    pip install --no-deps torchvision==0.28.0   # GNM only

Every side is a worker process, all alive together (peak memory is each process's own `ru_maxrss`, compilation
included); the parent asks them in turn, one at a time, so that one repeat of each case runs on each side before
the next repeat starts (interleaved: a slow minute of the machine hits every side alike). The public side goes first
and ours follow in an order rotated at every repeat (`turn_order`), so that over a multiple of their number each of
ours is asked right after the public side equally often: that turn is slower (0.7 to 1.3 s more a train step, in
CPU time too, for a reason not found; BENCHMARKS.md). Each side's first call of a case is reported apart (`first`:
compilation for JAX, allocator warm-up for torch) and is not a repeat.

NoMaD (96x96):
- `train`: one optimiser step at batch `--batch`, random images and labels. The public side is the body of
  `train_nomad` in train/vint_train/training/train_utils.py without its logging and visualisation: goal masks,
  the vision encoder, the distance and diffusion losses, AdamW (lr 1e-4), backward, step, and diffusers'
  `EMAModel(power=0.75)`. Ours: `make_steps(...).train_step` of each method in `--methods`.
- `single`: one observation against one goal, 8 samples, 10 denoising steps, the distance included, as the
  exploration-free loop of deployment/src/navigate.py runs it (its vision encoder and distance outside
  `torch.no_grad`, the denoising inside). Ours: `Policy.sample`.
- `window`: the same against a 10-node topomap window (distances to all 10, then 8 samples for the chosen
  subgoal). Ours: `Navigator.step`.

ViNT and GNM (the public configs vint.yaml / gnm.yaml, 85x64):
- `train`: the body of the public `train` in train_utils.py without its logging: the model in training mode
  (BatchNorm on batch statistics), `_compute_losses`' arithmetic (the distance and action losses, the cosine
  similarities it reports, alpha from the config), backward and the config's optimiser (ViNT AdamW lr 5e-4, GNM
  Adam lr 7e-4 with betas (0.9, 0.98), as train/train.py builds them; no EMA). Ours: `make_steps(...).train_step`
  of `--methods` (default vint_ft and vint_dcling, or gnm_ft and gnm_dcling).
- `single`: the model in evaluation mode on one observation window and one goal, outside `torch.no_grad` as
  navigate.py calls it. Ours: `Policy.sample`.
- `window`: the same on a 10-node window, the observation repeated for each node as navigate.py batches it.
  Ours: `Navigator.step` (one window encoded once against the 10 nodes).

torch runs with `--threads` intra-op threads and OMP_WAIT_POLICY=PASSIVE, so its idle threads do not spin while
another side works. The `torchvision` that the public nomad_vint.py imports without using is a stand-in module;
for GNM the installed torchvision's Python modules are read without its package initialisation (which loads
compiled operators this model does not use). Our workers set up host memory as the `dcling` command does
(`dcling_jax.host_memory`: huge pages for malloc's mapped memory, and with DCLING_REUSE_MEMORY=on freed memory
kept); the public side keeps glibc's defaults, as its own scripts do. To give it the same settings, put them in the
environment of this script, which every worker inherits: GLIBC_TUNABLES=glibc.malloc.hugetlb=1, and for the reuse
MALLOC_ARENA_MAX=1 MALLOC_MMAP_MAX_=0 MALLOC_TRIM_THRESHOLD_=68719476736. Ratios are public / ours, of the
minimum and of the median over the repeats.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
import types

import numpy as np

SAMPLES = 8
WINDOW = 10
DEFAULT_METHODS = {"nomad": ["nomad_ft", "dcling"], "vint": ["vint_ft", "vint_dcling"], "gnm": ["gnm_ft", "gnm_dcling"]}


# ---- the public PyTorch side -----------------------------------------------------------------------------


def public_config(visualnav: str, model: str = "nomad") -> tuple[dict, dict]:
    """The public train/config/<model>.yaml and the action statistics of its data_config.yaml."""
    import yaml

    with open(os.path.join(visualnav, "train", "config", f"{model}.yaml")) as f:
        config = yaml.safe_load(f)
    with open(os.path.join(visualnav, "train", "vint_train", "data", "data_config.yaml")) as f:
        stats = yaml.safe_load(f)["action_stats"]
    return config, stats


def torch_worker(args) -> dict:
    sys.path[:0] = [os.path.join(args.visualnav, "train")] + ([args.diffusion_policy] if args.diffusion_policy else [])
    if args.model == "gnm":  # torchvision's Python modules without its package initialisation (compiled operators)
        import importlib.util

        package = types.ModuleType("torchvision")
        package.__path__ = [os.path.dirname(importlib.util.find_spec("torchvision").origin)]
        sys.modules["torchvision"] = package
    else:
        sys.modules.setdefault("torchvision", types.ModuleType("torchvision"))  # imported, never used
    import torch

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    c, stats = public_config(args.visualnav, args.model)
    width, height = c["image_size"]  # our config's too (check_same_model)
    g = torch.Generator().manual_seed(1)
    b = args.batch
    obs = torch.randn(b, 3 * (c["context_size"] + 1), height, width, generator=g)
    goal = torch.randn(b, 3, height, width, generator=g)
    distance = torch.randint(0, 20, (b,), generator=g).float()
    action_mask = torch.ones(b)
    if args.model == "nomad":
        return nomad_cases(args, c, stats, obs, goal, distance, action_mask, g)
    return regression_cases(args, c, obs, goal, distance, action_mask, g)


def nomad_cases(args, c, stats, obs, goal, distance, action_mask, g) -> dict:
    import torch
    import torch.nn.functional as F
    from diffusers.schedulers.scheduling_ddpm import DDPMScheduler
    from diffusers.training_utils import EMAModel
    from diffusion_policy.model.diffusion.conditional_unet1d import ConditionalUnet1D
    from vint_train.models.nomad.nomad import DenseNetwork, NoMaD
    from vint_train.models.nomad.nomad_vint import NoMaD_ViNT, replace_bn_with_gn

    encoder = replace_bn_with_gn(NoMaD_ViNT(
        obs_encoding_size=c["encoding_size"], context_size=c["context_size"],
        mha_num_attention_heads=c["mha_num_attention_heads"], mha_num_attention_layers=c["mha_num_attention_layers"],
        mha_ff_dim_factor=c["mha_ff_dim_factor"]))
    unet = ConditionalUnet1D(input_dim=2, global_cond_dim=c["encoding_size"], down_dims=c["down_dims"],
                             cond_predict_scale=c["cond_predict_scale"])
    model = NoMaD(vision_encoder=encoder, noise_pred_net=unet, dist_pred_net=DenseNetwork(c["encoding_size"]))
    ema = EMAModel(model=model, power=0.75)
    optimizer = torch.optim.AdamW(model.parameters(), lr=float(c["lr"]))
    steps, horizon, alpha = c["num_diffusion_iters"], c["len_traj_pred"], float(c["alpha"])
    scheduler = DDPMScheduler(num_train_timesteps=steps, beta_schedule="squaredcos_cap_v2", clip_sample=True,
                              prediction_type="epsilon")
    low, high = (torch.tensor(stats[k], dtype=torch.float32) for k in ("min", "max"))
    b = len(obs)
    waypoints = torch.cumsum(torch.rand(b, horizon, 2, generator=g), dim=1)

    def train():
        model.train()
        goal_mask = (torch.rand((b,)) < float(c["goal_mask_prob"])).long()
        cond = model("vision_encoder", obs_img=obs, goal_img=goal, input_goal_mask=goal_mask)
        deltas = torch.diff(torch.cat([torch.zeros(b, 1, 2), waypoints], dim=1), dim=1)
        naction = 2 * (deltas - low) / (high - low) - 1
        dist_pred = model("dist_pred_net", obsgoal_cond=cond)
        visible = 1 - goal_mask.float()
        dist_loss = (F.mse_loss(dist_pred.squeeze(-1), distance) * visible).mean() / (1e-2 + visible.mean())
        noise = torch.randn(naction.shape)
        t = torch.randint(0, scheduler.config.num_train_timesteps, (b,)).long()
        noise_pred = model("noise_pred_net", sample=scheduler.add_noise(naction, noise, t), timestep=t, global_cond=cond)
        per_sample = F.mse_loss(noise_pred, noise, reduction="none").mean(dim=(1, 2))
        diffusion_loss = (per_sample * action_mask).mean() / (action_mask.mean() + 1e-2)
        loss = alpha * dist_loss + (1 - alpha) * diffusion_loss
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        ema.step(model)
        return loss.item()

    def tick(goals: int):
        model.eval()
        obs1 = obs[:1].repeat(goals, 1, 1, 1)
        cond = model("vision_encoder", obs_img=obs1, goal_img=goal[:goals], input_goal_mask=torch.zeros(goals).long())
        dists = model("dist_pred_net", obsgoal_cond=cond).flatten().detach().numpy()
        chosen = cond[int(np.argmin(dists))].unsqueeze(0)
        with torch.no_grad():
            chosen = chosen.repeat(SAMPLES, 1)
            naction = torch.randn((SAMPLES, horizon, 2))
            scheduler.set_timesteps(steps)
            for k in scheduler.timesteps[:]:
                noise_pred = model("noise_pred_net", sample=naction, timestep=k, global_cond=chosen)
                naction = scheduler.step(model_output=noise_pred, timestep=k, sample=naction).prev_sample
        return naction.numpy()

    return {"train": train, "single": lambda: tick(1), "window": lambda: tick(WINDOW)}


def regression_cases(args, c, obs, goal, distance, action_mask, g) -> dict:
    import torch
    import torch.nn.functional as F

    horizon, alpha, learn_angle = c["len_traj_pred"], float(c["alpha"]), c["learn_angle"]
    if args.model == "vint":
        from vint_train.models.vint.vint import ViNT

        model = ViNT(context_size=c["context_size"], len_traj_pred=horizon, learn_angle=learn_angle,
                     obs_encoder=c["obs_encoder"], obs_encoding_size=c["obs_encoding_size"],
                     late_fusion=c["late_fusion"], mha_num_attention_heads=c["mha_num_attention_heads"],
                     mha_num_attention_layers=c["mha_num_attention_layers"], mha_ff_dim_factor=c["mha_ff_dim_factor"])
    else:
        from vint_train.models.gnm.gnm import GNM

        model = GNM(c["context_size"], horizon, learn_angle, c["obs_encoding_size"], c["goal_encoding_size"])
    lr = float(c["lr"])
    optimizer = (torch.optim.AdamW(model.parameters(), lr=lr) if c["optimizer"].lower() == "adamw"
                 else torch.optim.Adam(model.parameters(), lr=lr, betas=(0.9, 0.98)))
    b = len(obs)
    heading = torch.rand(b, horizon, generator=g) * 2 * np.pi
    label = torch.cat([torch.cumsum(torch.rand(b, horizon, 2, generator=g), dim=1),
                       torch.stack([torch.cos(heading), torch.sin(heading)], dim=-1)], dim=-1)[..., :4 if learn_angle else 2]

    def reduce(unreduced):
        while unreduced.dim() > 1:
            unreduced = unreduced.mean(dim=-1)
        return (unreduced * action_mask).mean() / (action_mask.mean() + 1e-2)

    def train():
        model.train()
        dist_pred, action_pred = model(obs, goal)
        dist_loss = F.mse_loss(dist_pred.squeeze(-1), distance)
        action_loss = reduce(F.mse_loss(action_pred, label, reduction="none"))
        reported = [reduce(F.cosine_similarity(action_pred[:, :, :2], label[:, :, :2], dim=-1)),
                    reduce(F.cosine_similarity(action_pred[:, :, :2].flatten(1), label[:, :, :2].flatten(1), dim=-1))]
        if learn_angle:
            reported += [reduce(F.cosine_similarity(action_pred[:, :, 2:], label[:, :, 2:], dim=-1)),
                         reduce(F.cosine_similarity(action_pred[:, :, 2:].flatten(1), label[:, :, 2:].flatten(1), dim=-1))]
        loss = alpha * 1e-2 * dist_loss + (1 - alpha) * action_loss
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        return [loss.item()] + [r.item() for r in reported]

    def tick(goals: int):
        model.eval()
        distances, waypoints = model(obs[:1].repeat(goals, 1, 1, 1), goal[:goals])
        return distances.detach().numpy(), waypoints.detach().numpy()

    return {"train": train, "single": lambda: tick(1), "window": lambda: tick(WINDOW)}


# ---- our side ----------------------------------------------------------------------------------------------


def jax_worker(args, method_name: str) -> dict:
    from dcling_jax.host_memory import configure_process

    configure_process()  # as the `dcling` command does (only here: the public side keeps its environment)
    import jax

    from dcling_jax.actions import NOMAD_ACTION_STATS
    from dcling_jax.data.synthetic import random_batch
    from dcling_jax.diffusion import ddpm_schedule
    from dcling_jax.methods import get_method
    from dcling_jax.models.config import MODEL_CONFIGS
    from dcling_jax.navigation.policy import Policy
    from dcling_jax.navigation.topomap import Navigator
    from dcling_jax.training.loss import LossConfig
    from dcling_jax.training.optim import adamw
    from dcling_jax.training.state import TrainState
    from dcling_jax.training.steps import make_steps

    method = get_method(method_name)
    if method.model_type != args.model:
        raise SystemExit(f"--methods: {method_name} trains a {method.model_type} model, not {args.model}")
    config = MODEL_CONFIGS[args.model]()
    public, _ = public_config(args.visualnav, args.model)
    frozen, trainable = method.split(method.random_params(config, seed=0))
    tx = adamw(float(public["lr"]))
    loss_config = LossConfig(alpha=float(public["alpha"]))
    schedule = None if method.regresses else ddpm_schedule(config.num_diffusion_iters)
    steps = make_steps(method, config, tx, schedule, NOMAD_ACTION_STATS, loss_config)
    frozen = jax.device_put(frozen)
    holder = {"state": TrainState.create(trainable, tx, seed=0, batch_stats=method.init_batch_stats(config))}
    batch = jax.device_put(random_batch(config, args.batch, seed=1))

    def train():
        holder["state"], metrics = steps.train_step(frozen, holder["state"], batch)
        return float(metrics["loss"])

    cases = {"train": train}
    if method_name == f"{args.model}_ft":  # inference: the base model's, whichever method trained it
        base = get_method(args.model)
        weights = base.weights(base.random_params(config, seed=0), base.init_batch_stats(config))
        policy = Policy(base, config, weights, NOMAD_ACTION_STATS)
        rng = np.random.default_rng(0)
        width, height = config.image_size
        obs = rng.integers(0, 256, (config.num_obs_frames, height, width, 3), dtype=np.uint8)
        topomap = rng.integers(0, 256, (20, height, width, 3), dtype=np.uint8)
        navigator = Navigator(policy, topomap, num_samples=SAMPLES)
        key = jax.random.key(0)

        def single():
            waypoints, distances = policy.sample(obs, topomap[:1], np.zeros(1, np.int32), SAMPLES, key)
            return np.asarray(waypoints), np.asarray(distances)

        def window():
            navigator.closest_node = 8  # radius 4 plus the look-ahead: nodes 4..13, 10 goals
            return navigator.step(obs)

        cases.update(single=single, window=window)
    return cases


def turn_order(sides: list, repeat: int) -> list:
    """The sides in the order asked at `repeat` (from 0): the first (the public one), then the others rotated left
    by `repeat`."""
    first, ours = sides[:1], sides[1:]
    start = repeat % len(ours) if ours else 0
    return first + ours[start:] + ours[:start]


NOT_IN_PUBLIC = ("width_mult", "depth_mult", "diffusion_step_embed_dim")  # our configs' keys the public ones lack


def check_same_model(visualnav: str, model: str = "nomad") -> None:
    """Refuse to compare unless our default config of `model` is the checkout's <model>.yaml."""
    from dcling_jax.models.config import MODEL_CONFIGS

    public, _ = public_config(visualnav, model)
    ours = MODEL_CONFIGS[model]().to_dict()
    differ = {k: (public.get(k), v) for k, v in ours.items()
              if k not in NOT_IN_PUBLIC and list(np.atleast_1d(public.get(k))) != list(np.atleast_1d(v))}
    if differ:
        raise SystemExit(f"the checkout's {model}.yaml is not this project's default model: (public, ours) {differ}")


# ---- the protocol --------------------------------------------------------------------------------------------


def serve(cases: dict) -> None:
    """Answer one JSON line per request line on stdin: a case name -> its wall and CPU seconds."""
    print(json.dumps({"ready": sorted(cases)}), flush=True)
    for line in sys.stdin:
        name = line.strip()
        if name == "rss":
            print(json.dumps({"peak_rss_gib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20}), flush=True)
            continue
        wall, cpu = time.perf_counter(), time.process_time()
        cases[name]()
        print(json.dumps({"wall_s": time.perf_counter() - wall, "cpu_s": time.process_time() - cpu}), flush=True)


class Worker:
    def __init__(self, label: str, python: str, args, side: str):
        self.label = label
        cmd = [python, os.path.abspath(__file__), "--worker", side, "--model", args.model, "--visualnav", args.visualnav,
               "--batch", str(args.batch), "--threads", str(args.threads)]
        if args.diffusion_policy:
            cmd += ["--diffusion-policy", args.diffusion_policy]
        env = {**os.environ, "OMP_WAIT_POLICY": "PASSIVE", "OMP_NUM_THREADS": str(args.threads)}
        self.process = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
        self.cases = self._reply()["ready"]

    def _reply(self) -> dict:
        line = self.process.stdout.readline()
        if not line:
            raise SystemExit(f"{self.label}: the worker stopped (its error is above)")
        return json.loads(line)

    def ask(self, name: str) -> dict:
        self.process.stdin.write(name + "\n")
        self.process.stdin.flush()
        return self._reply()

    def close(self) -> None:
        self.process.stdin.close()
        self.process.wait()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--visualnav", required=True, help="a checkout of robodhruv/visualnav-transformer")
    parser.add_argument("--diffusion-policy", help="a checkout of real-stanford/diffusion_policy (NoMaD's U-Net)")
    parser.add_argument("--model", choices=tuple(DEFAULT_METHODS), default="nomad", help="the model compared")
    parser.add_argument("--torch-python", default=sys.executable, help="the Python with the public side's packages")
    parser.add_argument("--methods", nargs="+", help="ours, of that model (default: its full fine-tuning and D-CLING)")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--threads", type=int, default=os.cpu_count())
    parser.add_argument("--cases", nargs="+", default=["train", "single", "window"])
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    args = parser.parse_args()

    if args.worker:
        serve(torch_worker(args) if args.worker == "torch" else jax_worker(args, args.worker))
        return
    if args.batch < WINDOW:
        parser.error(f"--batch must be at least {WINDOW}: the public side's window takes its goals from the batch")
    if args.model == "nomad" and not args.diffusion_policy:
        parser.error("--diffusion-policy is needed for NoMaD (its U-Net is diffusion_policy's)")
    for path in (args.visualnav, args.diffusion_policy):
        if path is not None and not os.path.isdir(path):
            parser.error(f"{path} is not a folder (a checkout of the public repository)")

    check_same_model(args.visualnav, args.model)
    methods = args.methods or DEFAULT_METHODS[args.model]
    workers = [Worker("public", args.torch_python, args, "torch")]
    workers += [Worker(m, sys.executable, args, m) for m in methods]
    results: dict = {}
    for case in args.cases:
        sides = [w for w in workers if case in w.cases]
        for w in sides:  # first calls: compilation / warm-up, not repeats
            results.setdefault((case, w.label), {"first": w.ask(case)["wall_s"], "wall": [], "cpu": []})
        for repeat in range(args.repeats):
            for w in turn_order(sides, repeat):
                reply = w.ask(case)
                results[case, w.label]["wall"].append(reply["wall_s"])
                results[case, w.label]["cpu"].append(reply["cpu_s"])
            print(f"{case} repeat {repeat + 1}: " + ", ".join(
                f"{w.label} {results[case, w.label]['wall'][-1]:.3f} s" for w in sides), flush=True)
    rss = {w.label: w.ask("rss")["peak_rss_gib"] for w in workers}
    for w in workers:
        w.close()

    width, height = public_config(args.visualnav, args.model)[0]["image_size"]
    print(f"\n{args.model}, batch {args.batch}, {width}x{height}, {args.repeats} interleaved repeats, "
          f"torch threads {args.threads}")
    print("| case | side | first call s | min s | median s | CPU s (median) | public / side (min, median) |")
    print("|---|---|---|---|---|---|---|")
    for (case, label), r in results.items():
        base = results[case, "public"]
        ratio = "" if label == "public" else (f"{min(base['wall']) / min(r['wall']):.2f}x, "
                                                f"{statistics.median(base['wall']) / statistics.median(r['wall']):.2f}x")
        print(f"| {case} | {label} | {r['first']:.2f} | {min(r['wall']):.3f} | {statistics.median(r['wall']):.3f} | "
              f"{statistics.median(r['cpu']):.3f} | {ratio} |")
    print("| peak RSS GiB | " + ", ".join(f"{k} {v:.2f}" for k, v in rss.items())
          + " | " + ", ".join(f"{k}/public {v / rss['public']:.2f}x" for k, v in rss.items() if k != "public") + " |")


if __name__ == "__main__":
    main()
