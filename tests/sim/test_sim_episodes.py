"""Closed-loop scenarios: the expert as the policy succeeds everywhere, driving straight fails, outputs are written."""

import json

import numpy as np
import pytest

from dcling_jax.sim import scenarios
from dcling_jax.sim.episodes import (
    NODE_SPACING_M,
    ExpertController,
    StraightController,
    build_topomap,
    evaluate_scenario,
    mean_ci95,
    wilson_ci95,
)

SIZE = (48, 36)


@pytest.mark.parametrize("name", list(scenarios.SCENARIOS))
def test_expert_as_the_policy_succeeds_in_every_scenario(name, tmp_path):
    summary = evaluate_scenario(name, ExpertController(), trials=1, seed=0, out_dir=tmp_path, image_size=SIZE, progress=False)
    trial = summary["per_trial"][0]
    assert summary["success_rate"] == 1.0, trial
    assert trial["interventions"] == 0 and trial["collisions"] == 0
    assert (tmp_path / f"{name}_trial00.png").stat().st_size > 1000
    assert json.loads((tmp_path / f"{name}_summary.json").read_text())["success_rate"] == 1.0


def test_driving_straight_fails_basic_obstacle_by_intervention(tmp_path):
    summary = evaluate_scenario("basic_obstacle", StraightController(), trials=2, seed=0, out_dir=tmp_path, image_size=SIZE, progress=False)
    assert summary["success_rate"] == 0.0
    assert all(t["interventions"] + t["collisions"] > 0 for t in summary["per_trial"])
    lo, hi = summary["interventions_per_trial"]["ci95"]
    assert lo <= summary["interventions_per_trial"]["mean"] <= hi


@pytest.mark.parametrize("name, on_route", [("basic_obstacle", 1), ("single_obstacle", 1), ("multi_obstacle", 3)])
def test_the_route_reference_costs_one_intervention_per_unmapped_obstacle(name, on_route, tmp_path):
    # the lower bound of the closed-loop tables: the expert blind to what the map lacks drives into each unmapped
    # obstacle on its route; the operator takes it past each one, so it reaches the goal, unsafely
    summary = evaluate_scenario(name, ExpertController("map"), trials=1, seed=0, out_dir=tmp_path, image_size=SIZE, progress=False)
    trial = summary["per_trial"][0]
    assert summary["success_rate"] == 0.0 and trial["interventions"] == on_route and trial["reached_goal"]
    assert summary["success_ci95"] == pytest.approx(list(wilson_ci95(0, 1)))
    with pytest.raises(ValueError, match="knows"):
        ExpertController("everything")


def test_wilson_interval():
    lo, hi = wilson_ci95(8, 10)  # the textbook case: 0.8 of 10 -> [0.490, 0.943]
    assert lo == pytest.approx(0.4902, abs=1e-4) and hi == pytest.approx(0.9433, abs=1e-4)
    assert wilson_ci95(0, 10)[0] == pytest.approx(0.0, abs=1e-12) and wilson_ci95(10, 10)[1] == pytest.approx(1.0)
    assert wilson_ci95(10, 10)[0] == pytest.approx(0.7225, abs=1e-4)


def test_default_map_nodes_are_one_second_of_driving_apart():
    scene = scenarios.make_scenario_scene("single_obstacle", 0).with_image_size(SIZE)
    frames, _, _ = build_topomap(scene)
    gaps = np.linalg.norm(np.diff([f.pose[:2] for f in frames], axis=0), axis=1)
    assert NODE_SPACING_M == pytest.approx(0.45)
    assert np.all(gaps[:-1] > 0.44) and np.all(gaps[:-1] < 0.6)


def test_topomap_nodes_are_uniformly_spaced_frames_of_the_mapped_route():
    scene = scenarios.make_scenario_scene("basic_obstacle", 0).with_image_size(SIZE)
    frames, route, expert_time = build_topomap(scene, node_spacing_m=1.0)
    nodes = np.array([f.pose[:2] for f in frames])
    gaps = np.linalg.norm(np.diff(nodes, axis=0), axis=1)
    assert np.all(gaps[:-1] > 0.95) and np.all(gaps[:-1] < 1.2)
    assert np.linalg.norm(nodes[-1] - np.asarray(scene.goal)) < 0.3
    assert frames[0].rgb.shape == (SIZE[1], SIZE[0], 3) and frames[0].depth_m.dtype == np.float32
    assert expert_time > 10.0
    # the unmapped box is not in the map: the mapped route runs straight through where it stands
    box = next(b for b in scene.boxes if not b.in_map)
    assert np.min(np.abs(route[:, 1] - box.center[1])) < 0.3


class _RecordingController(StraightController):
    def __init__(self):
        self.histories = []
        self.topomap = None

    def reset(self, topomap):
        self.topomap = topomap

    def act(self, history):
        self.histories.append(history)
        self.last_info = {"closest_node": 0, "reached_goal": len(self.histories) >= 5}
        return np.array([0.3, 0.0])


def test_controller_gets_four_frames_oldest_first_and_can_declare_the_goal(tmp_path):
    controller = _RecordingController()
    summary = evaluate_scenario("single_obstacle", controller, trials=1, seed=0, out_dir=tmp_path, image_size=SIZE, progress=False)
    assert len(controller.histories) == 5 and summary["per_trial"][0]["steps"] == 5
    assert not summary["per_trial"][0]["reached_goal"]  # it declared the goal far from it
    last = controller.histories[-1]
    assert len(last) == 4 and last[0].rgb.shape == (SIZE[1], SIZE[0], 3)
    xs = [f.pose[0] for f in last]
    assert xs == sorted(xs) and xs[0] < xs[-1]
    assert len(controller.topomap) > 3


def test_a_controller_that_declares_six_context_frames_gets_six(tmp_path):
    controller = _RecordingController()
    controller.context_frames = 6  # ViNT's and GNM's context + 1 (NavigatorController takes its policy's)
    evaluate_scenario("single_obstacle", controller, trials=1, seed=0, out_dir=tmp_path, image_size=SIZE, progress=False)
    assert [len(h) for h in controller.histories] == [6] * 5
    first = controller.histories[0]
    assert all(np.array_equal(f.pose, first[0].pose) for f in first)  # one frame so far, repeated


def test_mean_ci95():
    mean, lo, hi = mean_ci95([1, 2, 3, 4])
    assert mean == 2.5 and lo == pytest.approx(2.5 - 3.182446 * np.std([1, 2, 3, 4], ddof=1) / 2, rel=1e-5)
    assert mean_ci95([3]) == (3.0, None, None)


def test_cli_eval_builds_the_controller_from_the_checkpoint_and_runs_every_scenario(tmp_path, monkeypatch, capsys):
    import sys
    import types

    from dcling_jax.cli import main as dcling

    loaded = []

    class FakeNavigatorController(StraightController):
        @classmethod
        def from_checkpoint(cls, ckpt_dir, **navigator_kwargs):
            loaded.append(ckpt_dir)
            return cls()

    fake = types.ModuleType("dcling_jax.navigation.topomap")
    fake.NavigatorController = FakeNavigatorController
    monkeypatch.setitem(sys.modules, "dcling_jax.navigation.topomap", fake)
    args = ["sim", "eval", "--checkpoint", str(tmp_path / "ckpt"), "--scenario", "all", "--trials", "1", "--out", str(tmp_path / "eval"), "--image-size", "32", "24", "--max-steps", "4"]
    assert dcling(args) == 0
    assert loaded == [str(tmp_path / "ckpt")]
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines() if line.startswith("{")]
    assert [line["scenario"] for line in lines] == list(scenarios.SCENARIOS)
    for name in scenarios.SCENARIOS:
        summary = json.loads((tmp_path / "eval" / f"{name}_summary.json").read_text())
        assert summary["per_trial"][0]["steps"] <= 4 and summary["success_rate"] == 0.0
        assert (tmp_path / "eval" / f"{name}_trial00.png").exists()


def test_cli_eval_runs_a_reference_row(tmp_path, capsys):
    from dcling_jax.cli import main as dcling

    args = ["sim", "eval", "--reference", "route", "--scenario", "single_obstacle", "--trials", "1", "--out", str(tmp_path),
            "--image-size", "32", "24"]
    assert dcling(args) == 0
    (line,) = [json.loads(line) for line in capsys.readouterr().out.splitlines() if line.startswith("{")]
    assert line["scenario"] == "single_obstacle" and line["success_rate"] == 0.0 and len(line["success_ci95"]) == 2
