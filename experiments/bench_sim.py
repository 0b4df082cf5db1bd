"""Simulator speed: dataset generation (frames per second, RGB + depth + expert + writing) and closed-loop
episode steps per second with the expert as the controller.

    python experiments/bench_sim.py --size 96 96 --trajectories 8 --scenario basic_obstacle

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

from dcling_jax.data.format import list_trajectories, read_traj_data
from dcling_jax.sim.episodes import ExpertController, build_topomap, run_episode
from dcling_jax.sim.generate import generate_dataset
from dcling_jax.sim.scenes import DOMAINS, make_scenario_scene


def bench_generation(domain: str, trajectories: int, size: tuple[int, int], out: Path) -> dict:
    generate_dataset(domain, 1, 999, out / "warmup", size, progress=False)
    wall, cpu = time.perf_counter(), time.process_time()
    folder = generate_dataset(domain, trajectories, 0, out / domain, size, progress=False)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    frames = sum(len(read_traj_data(folder / name)[0]) for name in list_trajectories(folder))
    return {"bench": "generate", "domain": domain, "size": list(size), "frames": frames, "fps": frames / wall, "cpu_s_per_frame": cpu / frames}


def bench_episode(scenario: str, size: tuple[int, int], trials: int) -> dict:
    steps, wall, cpu = 0, 0.0, 0.0
    for k in range(trials):
        scene = make_scenario_scene(scenario, k).with_image_size(size)
        topomap, route, expert_time = build_topomap(scene)
        w0, c0 = time.perf_counter(), time.process_time()
        trial = run_episode(scene, ExpertController(), topomap, route, time_limit_s=3 * expert_time + 30)
        wall += time.perf_counter() - w0
        cpu += time.process_time() - c0
        steps += trial.steps
    return {"bench": "episode", "scenario": scenario, "controller": "expert", "size": list(size), "steps": steps, "steps_per_s": steps / wall, "cpu_s_per_step": cpu / steps}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, nargs=2, default=(96, 96), metavar=("W", "H"))
    parser.add_argument("--trajectories", type=int, default=8)
    parser.add_argument("--domains", nargs="+", default=list(DOMAINS), choices=DOMAINS)
    parser.add_argument("--scenario", default="basic_obstacle")
    parser.add_argument("--trials", type=int, default=2)
    args = parser.parse_args()
    size = tuple(args.size)
    with tempfile.TemporaryDirectory() as tmp:
        for domain in args.domains:
            print(json.dumps(bench_generation(domain, args.trajectories, size, Path(tmp))), flush=True)
    print(json.dumps(bench_episode(args.scenario, size, args.trials)), flush=True)


if __name__ == "__main__":
    main()
