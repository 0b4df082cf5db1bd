"""`dcling sim generate` (demonstration datasets) and `dcling sim eval` (closed-loop scenarios of a checkpoint's
policy); the library: `sim/`, with the policy from `navigation/`."""

from __future__ import annotations

import argparse

from dcling_jax.navigation import LOCALIZATIONS
from dcling_jax.sim import REFERENCE_CONTROLLERS
from dcling_jax.sim.domains import DOMAINS
from dcling_jax.sim.scenarios import SCENARIOS

SCENARIO_CHOICES = tuple(SCENARIOS)


def add_commands(subparsers) -> None:
    sim = subparsers.add_parser("sim", help="MuJoCo simulator: generate RGB-D datasets, run closed-loop scenarios")
    sub = sim.add_subparsers(dest="sim_command", required=True)

    gen = sub.add_parser("generate", help="record expert demonstrations with depth into the dataset format")
    gen.add_argument("--domain", required=True, choices=DOMAINS)
    gen.add_argument("--trajectories", type=int, required=True, help="number of trajectories")
    gen.add_argument("--seed", type=int, default=0)
    gen.add_argument("--out", required=True, help="output folder (dataset, splits/, data_config.yaml)")
    gen.add_argument("--image-size", type=int, nargs=2, default=(160, 120), metavar=("W", "H"))
    gen.add_argument("--train-fraction", type=float, default=0.8)
    gen.set_defaults(func=_generate)

    ev = sub.add_parser("eval", help="run a policy checkpoint (or a reference controller) in the paper's scenarios")
    who = ev.add_mutually_exclusive_group(required=True)
    who.add_argument("--checkpoint", help="checkpoint folder of a trained or converted model")
    rows = "; ".join(f"{name}: {row}" for name, (_, row) in REFERENCE_CONTROLLERS.items())
    who.add_argument("--reference", choices=tuple(REFERENCE_CONTROLLERS), help=f"a reference row instead of a policy: {rows}")
    ev.add_argument("--scenario", required=True, choices=SCENARIO_CHOICES + ("all",))
    ev.add_argument("--trials", type=int, default=5)
    ev.add_argument("--seed", type=int, default=0)
    ev.add_argument("--out", required=True, help="folder for the summary JSON and the top-view plots")
    ev.add_argument("--image-size", type=int, nargs=2, default=(160, 120), metavar=("W", "H"))
    ev.add_argument("--max-steps", type=int, default=None, help="cap on policy steps per trial (short smoke runs)")
    ev.add_argument("--localization", choices=LOCALIZATIONS, default="learned",
                    help="localise on the map with the policy's distance head (as deployed) or with the robot's true "
                         "position (to rank waypoint policies alone)")
    ev.set_defaults(func=_eval)


def _generate(args: argparse.Namespace) -> int:
    from dcling_jax.sim.generate import generate_dataset

    folder = generate_dataset(args.domain, args.trajectories, args.seed, args.out, tuple(args.image_size), args.train_fraction)
    print(f"wrote {args.trajectories} trajectories to {folder}; splits and data_config.yaml in {args.out}")
    return 0


def _eval(args: argparse.Namespace) -> int:
    import json

    from dcling_jax import compilation_cache
    from dcling_jax.navigation.topomap import NavigatorController
    from dcling_jax.sim.episodes import ExpertController, evaluate_scenario
    from dcling_jax.sim.generate import EXPERT_SPEED_M_S, RATE_HZ

    if args.reference:
        controller = ExpertController(REFERENCE_CONTROLLERS[args.reference][0])
    else:
        compilation_cache.enable()
        # Waypoints come in the simulator datasets' spacing units: EXPERT_SPEED_M_S / RATE_HZ metres each.
        controller = NavigatorController.from_checkpoint(args.checkpoint, max_v=EXPERT_SPEED_M_S, frame_rate=RATE_HZ,
                                                         localization=args.localization)
    names = SCENARIO_CHOICES if args.scenario == "all" else (args.scenario,)
    for name in names:
        summary = evaluate_scenario(name, controller, args.trials, args.seed, args.out, tuple(args.image_size), args.max_steps)
        brief = {k: summary[k] for k in ("scenario", "success_rate", "success_ci95", "interventions_per_trial", "collisions_per_trial", "path_length_m", "time_s")}
        print(json.dumps(brief))
    return 0
