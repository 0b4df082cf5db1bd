"""The public NoMaD dataset layout, extended with depth: read, write and validate.

```
<data_folder>/<traj_name>/0.jpg ... (N-1).jpg    RGB frames, any size (160x120 in the simulator)
<data_folder>/<traj_name>/traj_data.pkl          pickled {"position": (N, 2) odometry x, y in metres,
                                                          "yaw": (N,) or (N, 1) radians}
<data_folder>/<traj_name>/depth/0.png ...        optional: 16-bit single-channel PNG per frame, same size as the frame
<data_folder>/<traj_name>/depth.json             beside depth/: {"source": what made it, "kind": "metric" | "relative"}
<split_folder>/traj_names.txt                    one trajectory name per line (`make_split` writes train/ and test/)
<data_folder>/frame_annotations.json             optional: {annotation: {traj_name: [one 0/1 per frame]}}, flags the
                                                 benchmarks score subsets on (the simulator writes "obstacle_ahead")
```

Depth PNG values: kind "metric" stores millimetres (0 = no reading, values beyond 65.535 m saturate); kind
"relative" (a relative-depth model) stores 1 + 65534 * r with r in [0, 1] growing with distance, normalised per
frame (0 = no reading). `validate_dataset` lists every problem it finds as a `Problem` naming trajectory and file;
`format_report` turns the list into the text that `dcling data check` prints and training raises.
"""

from __future__ import annotations

import dataclasses
import json
import pickle
import random
from pathlib import Path

import cv2
import numpy as np
from PIL import Image
from tqdm import tqdm

from dcling_jax.errors import UserError, check_output
from dcling_jax.safe_pickle import RefusedGlobal, unpickle

TRAJ_DATA = "traj_data.pkl"
DEPTH_DIR = "depth"
DEPTH_META = "depth.json"
SPLIT_FILE = "traj_names.txt"
FRAME_ANNOTATIONS = "frame_annotations.json"
DEPTH_KINDS = ("metric", "relative")
MAX_DEPTH_PNG = 65535
MAX_MEDIAN_STEP_M = 5.0  # see validate_trajectory


class DatasetError(UserError, ValueError):
    """A dataset file is missing or malformed: `path` names the file, `detail` says what is wrong and what to do."""

    def __init__(self, path: str | Path, detail: str):
        super().__init__(f"{path}: {detail}")
        self.path = str(path)
        self.detail = detail


class InvalidDatasetError(UserError, ValueError):
    """`validate_dataset` found problems; the message is the full report."""


@dataclasses.dataclass(frozen=True)
class Problem:
    """One thing wrong with a dataset: the trajectory (None for the dataset itself), the file, what is wrong."""

    trajectory: str | None
    file: str | None
    message: str

    def __str__(self) -> str:
        where = "/".join(part for part in (self.trajectory, self.file) if part) or "dataset"
        return f"{where}: {self.message}"


@dataclasses.dataclass(frozen=True)
class DepthMeta:
    """Contents of depth.json: what produced the depth PNGs and whether they are metric."""

    source: str
    kind: str


def frame_path(traj_dir: Path, index: int) -> Path:
    return Path(traj_dir) / f"{index}.jpg"


def depth_path(traj_dir: Path, index: int) -> Path:
    return Path(traj_dir) / DEPTH_DIR / f"{index}.png"


def read_traj_data(traj_dir: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """traj_data.pkl -> positions float64 (N, 2), yaw float64 (N,). Raises DatasetError naming the file (and the
    key, when a value is not numbers).

    The pickle is read with `safe_pickle.unpickle`: only builtins and numpy arrays, dtypes and scalars are
    built, and a pickle that names any other global (a `__reduce__` calling `os.system`, say) is refused before
    anything it names is imported or called."""
    path = Path(traj_dir) / TRAJ_DATA
    try:
        with open(path, "rb") as f:
            data = unpickle(f)
    except FileNotFoundError:
        raise DatasetError(path, f"missing; every trajectory folder needs {TRAJ_DATA}") from None
    except RefusedGlobal as err:
        raise DatasetError(
            path,
            f"refused to unpickle: it refers to {err.name}, but a {TRAJ_DATA} holds only dicts, lists, numbers, strings "
            "and numpy arrays (loading anything else could run code); rewrite it from trusted data with write_trajectory",
        ) from None
    except Exception as err:
        raise DatasetError(path, f"unreadable ({err}); rewrite it with write_trajectory") from None
    if not isinstance(data, dict) or "position" not in data or "yaw" not in data:
        raise DatasetError(path, "must be a dict with keys 'position' and 'yaw'")
    positions = _float_array(path, data, "position")
    yaw = _float_array(path, data, "yaw")
    if yaw.ndim == 2 and yaw.shape[1] == 1:
        yaw = yaw[:, 0]
    if positions.ndim != 2 or positions.shape[1] != 2:
        raise DatasetError(path, f"'position' has shape {positions.shape}, expected (N, 2)")
    if yaw.shape != (len(positions),):
        raise DatasetError(path, f"'yaw' has shape {yaw.shape}, expected ({len(positions)},) to match 'position'")
    return positions, yaw


def _float_array(path: Path, data: dict, key: str) -> np.ndarray:
    """data[key] as a float64 array; DatasetError naming the file and the key when it does not hold numbers."""
    try:
        return np.asarray(data[key], dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as err:
        raise DatasetError(path, f"{key!r} does not hold numbers ({err}); it must be an array of floats") from None


def read_depth_meta(traj_dir: str | Path) -> DepthMeta | None:
    """depth.json of a trajectory, or None when the trajectory has no depth.json."""
    path = Path(traj_dir) / DEPTH_META
    if not path.exists():
        return None
    try:
        meta = json.loads(path.read_text())
        result = DepthMeta(source=str(meta["source"]), kind=str(meta["kind"]))
    except (ValueError, KeyError, TypeError) as err:
        raise DatasetError(path, f"must be JSON with 'source' and 'kind' ({err})") from None
    if result.kind not in DEPTH_KINDS:
        raise DatasetError(path, f"kind {result.kind!r} is not one of {DEPTH_KINDS}")
    return result


def write_depth_meta(traj_dir: str | Path, source: str, kind: str) -> None:
    if kind not in DEPTH_KINDS:
        raise ValueError(f"depth kind {kind!r} is not one of {DEPTH_KINDS}")
    if not source:
        raise ValueError("depth_source must name what produced the depth (e.g. 'mujoco', a model name)")
    (Path(traj_dir) / DEPTH_META).write_text(json.dumps({"source": source, "kind": kind}, indent=1) + "\n")


def write_frame_annotations(data_folder: str | Path, annotations: dict[str, dict[str, np.ndarray]]) -> None:
    """Write {annotation: {traj_name: bool (N,) per frame}} as the dataset's frame_annotations.json."""
    data = {key: {name: [int(bool(v)) for v in flags] for name, flags in per_traj.items()} for key, per_traj in annotations.items()}
    (Path(data_folder) / FRAME_ANNOTATIONS).write_text(json.dumps(data, separators=(",", ":")) + "\n")


def read_frame_annotations(data_folder: str | Path) -> dict[str, dict[str, np.ndarray]]:
    """The dataset's frame_annotations.json as {annotation: {traj_name: bool (N,)}}; {} when it has none."""
    path = Path(data_folder) / FRAME_ANNOTATIONS
    if not path.exists():
        return {}
    try:
        raw = json.loads(path.read_text())
        return {
            str(key): {str(name): np.asarray(flags, dtype=np.int64).astype(bool) for name, flags in per_traj.items()}
            for key, per_traj in raw.items()
        }
    except (ValueError, TypeError, AttributeError) as err:
        raise DatasetError(path, f"must be JSON {{annotation: {{trajectory: [0 or 1 per frame]}}}} ({err})") from None


def read_depth_png(path: str | Path) -> np.ndarray:
    """A depth PNG -> its raw uint16 (H, W) values. Raises DatasetError if it is not a 16-bit single-channel PNG."""
    depth = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if depth is None:
        raise DatasetError(path, "missing or unreadable depth PNG")
    if depth.dtype != np.uint16 or depth.ndim != 2:
        raise DatasetError(path, f"depth must be a 16-bit single-channel PNG, got {depth.dtype} {depth.shape}")
    return depth


def metric_depth_to_png(depth_m: np.ndarray) -> np.ndarray:
    """float metres (H, W) -> uint16 millimetres; NaN, inf and values <= 0 become 0 (no reading)."""
    depth_m = np.asarray(depth_m, dtype=np.float64)
    valid = np.isfinite(depth_m) & (depth_m > 0)
    mm = np.where(valid, np.rint(np.where(valid, depth_m, 0.0) * 1000.0), 0.0)
    return np.clip(mm, 0, MAX_DEPTH_PNG).astype(np.uint16)


def write_depth_png(path: str | Path, values: np.ndarray) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), np.asarray(values, dtype=np.uint16)):
        raise DatasetError(path, "could not write the depth PNG")


def write_trajectory(
    folder: str | Path,
    name: str,
    rgb_frames: np.ndarray,
    positions: np.ndarray,
    yaw: np.ndarray,
    depth_m: np.ndarray | None = None,
    depth_source: str = "",
    jpeg_quality: int = 95,
) -> Path:
    """Write one trajectory: uint8 (N, H, W, 3) RGB frames, positions (N, 2) m, yaw (N,) rad, optional metric
    depth (N, H, W) in metres (NaN/inf/<=0 = no reading) with `depth_source` naming its origin. Returns its folder."""
    rgb_frames = np.asarray(rgb_frames)
    positions = np.asarray(positions, dtype=np.float64)
    yaw = np.asarray(yaw, dtype=np.float64).reshape(-1)
    n = len(rgb_frames)
    if rgb_frames.dtype != np.uint8 or rgb_frames.ndim != 4 or rgb_frames.shape[-1] != 3:
        raise ValueError(f"trajectory {name}: rgb_frames must be uint8 (N, H, W, 3), got {rgb_frames.dtype} {rgb_frames.shape}")
    if positions.shape != (n, 2) or yaw.shape != (n,):
        raise ValueError(f"trajectory {name}: positions {positions.shape} and yaw {yaw.shape} must be ({n}, 2) and ({n},)")
    if depth_m is not None and np.shape(depth_m) != rgb_frames.shape[:3]:
        raise ValueError(f"trajectory {name}: depth_m has shape {np.shape(depth_m)}, expected {rgb_frames.shape[:3]}")
    traj_dir = Path(folder) / name
    traj_dir.mkdir(parents=True, exist_ok=True)
    for i, frame in enumerate(rgb_frames):
        Image.fromarray(frame).save(frame_path(traj_dir, i), quality=jpeg_quality)
    with open(traj_dir / TRAJ_DATA, "wb") as f:
        pickle.dump({"position": positions, "yaw": yaw}, f)
    if depth_m is not None:
        write_depth_meta(traj_dir, depth_source, "metric")
        for i, depth in enumerate(depth_m):
            write_depth_png(depth_path(traj_dir, i), metric_depth_to_png(depth))
    return traj_dir


def read_split(split_folder: str | Path) -> list[str]:
    """Trajectory names listed in <split_folder>/traj_names.txt (blank lines ignored)."""
    path = Path(split_folder) / SPLIT_FILE
    if not path.exists():
        raise DatasetError(path, "missing; create the split with `dcling data split`")
    return [line.strip() for line in path.read_text().splitlines() if line.strip()]


def write_split(split_folder: str | Path, names: list[str]) -> None:
    split_folder = Path(split_folder)
    split_folder.mkdir(parents=True, exist_ok=True)
    (split_folder / SPLIT_FILE).write_text("".join(f"{name}\n" for name in names))


def list_trajectories(folder: str | Path) -> list[str]:
    """Names of the sub-folders of `folder` that hold a traj_data.pkl, sorted. DatasetError if `folder` is not a folder."""
    folder = Path(folder)
    if not folder.is_dir():
        problem = "is not a folder" if folder.exists() else "does not exist"
        raise DatasetError(folder, f"dataset folder {problem}; give the folder that holds the trajectory folders")
    return sorted(p.name for p in folder.iterdir() if (p / TRAJ_DATA).is_file())


def is_trajectory_folder(path: Path) -> bool:
    """Whether `path` holds only what `write_trajectory` writes (numbered frames, traj_data.pkl, depth.json and a
    depth/ of numbered PNGs): the trajectory folders that `--force` may replace."""
    path = Path(path)
    if not path.is_dir():
        return False
    for entry in path.iterdir():
        if entry.name == DEPTH_DIR and entry.is_dir() and not entry.is_symlink():
            if not all(_is_numbered_file(p, ".png") for p in entry.iterdir()):
                return False
        elif not (_is_numbered_file(entry, ".jpg") or (entry.name in (TRAJ_DATA, DEPTH_META) and entry.is_file())):
            return False
    return True


def _is_numbered_file(path: Path, suffix: str) -> bool:
    return path.is_file() and path.suffix == suffix and path.stem.isdigit()


def is_split_folder(path: Path) -> bool:
    """Whether `path` is a folder holding traj_names.txt (a plain file) and nothing else: the split folders
    `--force` may replace."""
    path = Path(path)
    names = path / SPLIT_FILE
    return path.is_dir() and [p.name for p in path.iterdir()] == [SPLIT_FILE] and names.is_file() and not names.is_symlink()


def check_train_fraction(train_fraction: float) -> None:
    """UserError unless 0 < train_fraction <= 1."""
    if not 0.0 < train_fraction <= 1.0:
        raise UserError(
            f"the train fraction must be in (0, 1], got {train_fraction}; give the share of trajectories for training, e.g. 0.8"
        )


def make_split(
    data_folder: str | Path, out_folder: str | Path, train_fraction: float = 0.8, seed: int = 0, force: bool = False
) -> tuple[list[str], list[str]]:
    """Shuffle the trajectories of `data_folder` (seeded) and write out_folder/{train,test}/traj_names.txt, the first
    int(train_fraction * count) names going to train, as the public `data_split.py` does.

    An existing train/ or test/ is refused (UserError) unless `force`, and even then replaced only when it holds
    just traj_names.txt; nothing is written until both have passed."""
    check_train_fraction(train_fraction)
    names = list_trajectories(data_folder)
    if not names:
        raise DatasetError(data_folder, f"no trajectory folders (sub-folders with {TRAJ_DATA}) to split")
    splits = {part: Path(out_folder) / part for part in ("train", "test")}
    for folder in splits.values():
        check_output(folder, force, what="split folder", ours=is_split_folder)
    random.Random(seed).shuffle(names)
    cut = int(train_fraction * len(names))
    write_split(splits["train"], names[:cut])
    write_split(splits["test"], names[cut:])
    return names[:cut], names[cut:]


def _indices(label: str, indices: list[int], total: int) -> str:
    shown = ", ".join(str(i) for i in indices[:10]) + (", ..." if len(indices) > 10 else "")
    return f"{label} {shown} ({len(indices)} of {total})"


def _image_size(path: Path) -> tuple[int, int] | None:
    """(width, height) of a decodable image, or None."""
    try:
        with Image.open(path) as image:
            image.load()
            return image.size
    except (OSError, ValueError, Image.DecompressionBombError):
        return None


def _numbered_files(folder: Path, suffix: str) -> set[int]:
    if not folder.is_dir():
        return set()
    return {int(p.stem) for p in folder.glob(f"*{suffix}") if p.stem.isdigit()}


def validate_trajectory(
    traj_dir: Path,
    require_depth: bool = False,
    jump_factor: float = 10.0,
    min_jump_m: float = 0.5,
    max_median_step_m: float = MAX_MEDIAN_STEP_M,
) -> list[Problem]:
    """Every problem of one trajectory folder (see `validate_dataset`).

    Two odometry checks complement each other: the jump check is relative to the trajectory's median step, so it
    finds single glitches but passes odometry scaled uniformly (in millimetres instead of metres, or by 1e30);
    the median step, bounded by `max_median_step_m` (5 m per frame, 20 m/s at the public datasets' 4 Hz, seven
    times the spacing of the fastest public dataset, TartanDrive's 0.72 m, and 33 times the simulator's 0.15 m),
    catches those."""
    name = traj_dir.name
    if not traj_dir.is_dir():
        return [Problem(name, None, "listed in the split but its folder does not exist")]
    try:
        positions, yaw = read_traj_data(traj_dir)
    except DatasetError as err:
        return [Problem(name, TRAJ_DATA, err.detail)]
    problems = []
    n = len(positions)
    if n == 0:
        return [Problem(name, TRAJ_DATA, "has no positions (empty trajectory)")]
    bad = np.flatnonzero(~np.isfinite(positions).all(axis=1) | ~np.isfinite(yaw))
    if len(bad):
        problems.append(Problem(name, TRAJ_DATA, _indices("NaN or infinite odometry at frames", bad.tolist(), n)))
    steps = np.hypot(*np.diff(positions, axis=0).T)  # hypot: no overflow to inf for positions up to ~1e307
    finite_steps = steps[np.isfinite(steps)]
    if len(finite_steps):
        median = float(np.median(finite_steps))
        if median > max_median_step_m:
            problems.append(Problem(name, TRAJ_DATA, f"median step between frames of {median:.3g} m, implausible for a robot "
                                    f"(at most {max_median_step_m:g} m); 'position' must be in metres (is the odometry scaled?)"))
        limit = max(jump_factor * median, min_jump_m)
        jumps = np.flatnonzero(steps > limit) + 1
        if len(jumps):
            problems.append(Problem(name, TRAJ_DATA, _indices(f"odometry jumps more than {limit:.3g} m at frames", jumps.tolist(), n)))
    frames = _numbered_files(traj_dir, ".jpg")
    if len(frames) != n:
        problems.append(Problem(name, None, f"{len(frames)} frames (*.jpg) but {n} positions in {TRAJ_DATA}"))
    missing = [i for i in range(n) if i not in frames]
    if missing:
        problems.append(Problem(name, None, _indices("missing frames", missing, n)))
    sizes = {i: _image_size(frame_path(traj_dir, i)) for i in sorted(frames) if i < n}
    for i, size in sizes.items():
        if size is None:
            problems.append(Problem(name, f"{i}.jpg", "unreadable frame (not a decodable image)"))
    if require_depth or (traj_dir / DEPTH_DIR).exists() or (traj_dir / DEPTH_META).exists():
        problems += _validate_depth(traj_dir, n, sizes)
    return problems


def _validate_depth(traj_dir: Path, n: int, sizes: dict[int, tuple[int, int] | None]) -> list[Problem]:
    name = traj_dir.name
    problems = []
    try:
        if read_depth_meta(traj_dir) is None:
            problems.append(Problem(name, DEPTH_META, "missing; depth needs a depth.json naming its source (`dcling data add-depth`)"))
    except DatasetError as err:
        problems.append(Problem(name, DEPTH_META, err.detail))
    present = _numbered_files(traj_dir / DEPTH_DIR, ".png")
    missing = [i for i in range(n) if i not in present]
    if missing:
        problems.append(Problem(name, DEPTH_DIR, _indices("missing depth for frames", missing, n)))
    for i in sorted(present):
        if i >= n:
            continue
        file = f"{DEPTH_DIR}/{i}.png"
        depth = cv2.imread(str(depth_path(traj_dir, i)), cv2.IMREAD_UNCHANGED)
        if depth is None:
            problems.append(Problem(name, file, "unreadable depth PNG"))
        elif depth.dtype != np.uint16 or depth.ndim != 2:
            problems.append(Problem(name, file, f"depth must be 16-bit single-channel, got {depth.dtype} with shape {depth.shape}"))
        elif sizes.get(i) is not None and (depth.shape[1], depth.shape[0]) != sizes[i]:
            problems.append(Problem(name, file, f"depth is {depth.shape[1]}x{depth.shape[0]} but frame {i}.jpg is {sizes[i][0]}x{sizes[i][1]}"))
    return problems


def validate_dataset(
    folder: str | Path,
    split_folder: str | Path | None = None,
    *,
    require_depth: bool = False,
    jump_factor: float = 10.0,
    min_jump_m: float = 0.5,
    max_median_step_m: float = MAX_MEDIAN_STEP_M,
    progress: bool = True,
) -> list[Problem]:
    """Check the trajectories of `folder` (those listed in split_folder/traj_names.txt, or every sub-folder).

    Reports: a missing folder or split file, an empty split, a listed trajectory without folder, a missing or
    malformed or refused traj_data.pkl (a pickle naming anything but builtins and numpy arrays), NaN/inf odometry,
    an implausible median step (more than max_median_step_m, scaled odometry), odometry jumps (a step longer than
    max(jump_factor x the median step, min_jump_m)), frame count != position count, missing or undecodable frames, and for trajectories with
    depth (or all, with `require_depth`): depth.json, missing/unreadable/non-16-bit/wrong-size depth PNGs.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return [Problem(None, str(folder), "dataset folder does not exist")]
    if split_folder is None:
        names = sorted(p.name for p in folder.iterdir() if p.is_dir())
        if not names:
            return [Problem(None, str(folder), "no trajectory folders")]
    else:
        try:
            names = read_split(split_folder)
        except DatasetError as err:
            return [Problem(None, str(Path(split_folder) / SPLIT_FILE), err.detail)]
        if not names:
            return [Problem(None, str(Path(split_folder) / SPLIT_FILE), "empty split: it lists no trajectories")]
    problems = []
    for name in tqdm(names, desc=f"checking {folder.name}", unit="traj", disable=not progress):
        problems += validate_trajectory(folder / name, require_depth, jump_factor, min_jump_m, max_median_step_m)
    return problems


def format_report(folder: str | Path, problems: list[Problem], split_folder: str | Path | None = None) -> str:
    """Human-readable report of `validate_dataset`'s result, one line per problem."""
    where = f"{folder}" + (f" (split {split_folder})" if split_folder is not None else "")
    if not problems:
        return f"{where}: OK"
    trajectories = {p.trajectory for p in problems if p.trajectory}
    lines = [f"{where}: {len(problems)} problem(s) in {len(trajectories)} trajectory folder(s)"]
    lines += [f"  {problem}" for problem in problems]
    lines.append("Fix or remove the trajectories named above (or drop them from traj_names.txt), then run `dcling data check` again.")
    return "\n".join(lines)


def ensure_valid(folder: str | Path, split_folder: str | Path | None = None, *, require_depth: bool = False) -> None:
    """Raise InvalidDatasetError carrying the full report if `validate_dataset` finds anything (used by training)."""
    problems = validate_dataset(folder, split_folder, require_depth=require_depth)
    if problems:
        raise InvalidDatasetError(format_report(folder, problems, split_folder))
