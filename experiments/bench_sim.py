"""Simulator speed: dataset generation (frames per second, RGB + depth + expert + writing) and closed-loop
episode steps per second, with the expert as the controller and with a NoMaD policy driving through the
topological-map navigator.

    python experiments/bench_sim.py --size 96 96 --trajectories 8 --scenario basic_obstacle [--checkpoint CKPT]

The policy is CKPT's (any checkpoint `Policy.from_checkpoint` reads) or, without `--checkpoint`, a full-size
NoMaD with random weights (speed does not depend on the values); its steps are timed after one warm-up trial
that compiles the navigator's functions, `--max-steps` policy steps per trial (the navigator's goal declarations
are ignored, so that every trial runs that long).

Generation counts every recorded frame over the wall time of `generate_dataset` (scene building, planning,
rendering, depth conversion, JPEG and 16-bit PNG writing, splits). Episode speed counts policy steps over the
wall time of the episodes (topological map excluded). Prints one JSON line per measurement, including the
process CPU time, since on a shared machine the wall time also measures the neighbours.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from bench_inference import random_policy

from dcling_jax.data.format import list_trajectories, read_traj_data
from dcling_jax.models.config import NomadConfig
from dcling_jax.navigation.topomap import NavigatorController
from dcling_jax.sim.episodes import ExpertController, build_topomap, run_episode
from dcling_jax.sim.generate import EXPERT_SPEED_M_S, RATE_HZ, generate_dataset
from dcling_jax.sim.domains import DOMAINS
from dcling_jax.sim.scenarios import make_scenario_scene


def bench_generation(domain: str, trajectories: int, size: tuple[int, int], out: Path) -> dict:
    generate_dataset(domain, 1, 999, out / f"warmup_{domain}", size, progress=False)
    wall, cpu = time.perf_counter(), time.process_time()
    folder = generate_dataset(domain, trajectories, 0, out / domain, size, progress=False)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    frames = sum(len(read_traj_data(folder / name)[0]) for name in list_trajectories(folder))
    return {"bench": "generate", "domain": domain, "size": list(size), "frames": frames, "fps": frames / wall, "cpu_s_per_frame": cpu / frames}


def bench_episode(scenario: str, size: tuple[int, int], trials: int, controller, name: str, max_steps: int | None = None) -> dict:
    steps, wall, cpu = 0, 0.0, 0.0
    for k in range(trials):
        scene = make_scenario_scene(scenario, k).with_image_size(size)
        topomap, route, expert_time = build_topomap(scene)
        w0, c0 = time.perf_counter(), time.process_time()
        trial = run_episode(scene, controller, topomap, route, time_limit_s=3 * expert_time + 30, max_steps=max_steps)
        wall += time.perf_counter() - w0
        cpu += time.process_time() - c0
        steps += trial.steps
    return {"bench": "episode", "scenario": scenario, "controller": name, "size": list(size), "steps": steps,
            "steps_per_s": steps / wall, "cpu_s_per_step": cpu / steps}


class KeepDriving:
    """A controller whose goal declarations are dropped, so that a timed trial runs its `max_steps`."""

    def __init__(self, controller):
        self.controller = controller
        self.last_info: dict = {}

    def reset(self, topomap) -> None:
        self.controller.reset(topomap)

    def act(self, history):
        waypoint = self.controller.act(history)
        self.last_info = {k: v for k, v in self.controller.last_info.items() if k != "reached_goal"}
        return waypoint


def nomad_controller(checkpoint: Path | None) -> tuple[NavigatorController, str]:
    """The navigator on CKPT's policy, or on a full-size NoMaD with random weights."""
    if checkpoint is not None:
        return NavigatorController.from_checkpoint(checkpoint, max_v=EXPERT_SPEED_M_S, frame_rate=RATE_HZ), str(checkpoint)
    return NavigatorController(random_policy(NomadConfig()), max_v=EXPERT_SPEED_M_S, frame_rate=RATE_HZ), "NoMaD full size, random weights"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, nargs=2, default=(96, 96), metavar=("W", "H"))
    parser.add_argument("--trajectories", type=int, default=8)
    parser.add_argument("--domains", nargs="+", default=list(DOMAINS), choices=DOMAINS)
    parser.add_argument("--scenario", default="basic_obstacle")
    parser.add_argument("--trials", type=int, default=2)
    parser.add_argument("--checkpoint", type=Path, help="the policy to time (default: a random full-size NoMaD)")
    parser.add_argument("--max-steps", type=int, default=40, help="policy steps per timed trial")
    parser.add_argument("--skip-generation", action="store_true")
    args = parser.parse_args()
    size = tuple(args.size)
    if not args.skip_generation:
        with tempfile.TemporaryDirectory() as tmp:
            for domain in args.domains:
                print(json.dumps(bench_generation(domain, args.trajectories, size, Path(tmp))), flush=True)
    print(json.dumps(bench_episode(args.scenario, size, args.trials, ExpertController(), "expert")), flush=True)
    controller, name = nomad_controller(args.checkpoint)
    controller = KeepDriving(controller)
    bench_episode(args.scenario, size, 1, controller, name, max_steps=3)  # compiles
    print(json.dumps(bench_episode(args.scenario, size, args.trials, controller, name, args.max_steps)), flush=True)


if __name__ == "__main__":
    main()
