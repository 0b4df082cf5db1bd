"""`dcling data ...`: check, split, add-depth, import-bag (the library: `data/`)."""

from __future__ import annotations


def _check(args) -> int:
    from dcling_jax.data.format import format_report, validate_dataset

    problems = validate_dataset(args.dir, args.split, require_depth=args.require_depth)
    print(format_report(args.dir, problems, args.split))
    return 1 if problems else 0


def _split(args) -> int:
    from pathlib import Path

    from dcling_jax.data.format import make_split

    name = args.name or Path(args.dir).resolve().name
    out = Path(args.out) / name
    train, test = make_split(args.dir, out, args.split, args.seed, force=args.force)
    print(f"{name}: {len(train)} train and {len(test)} test trajectories written to {out}/{{train,test}}/traj_names.txt")
    return 0


def _add_depth(args) -> int:
    from dcling_jax.data.depth import add_depth

    written = add_depth(args.dir, args.model, batch_size=args.batch_size, device=args.device)
    print(f"{args.dir}: wrote depth for {written} frames")
    return 0


def _import_bag(args) -> int:
    from dcling_jax.data.bags import import_bag

    traj = import_bag(args.bag, args.out, args.image_topic, args.odom_topic, args.depth_topic, args.rate, args.name, force=args.force)
    print(f"wrote {traj}")
    return 0


def add_commands(subparsers) -> None:
    data = subparsers.add_parser("data", help="datasets: check, split, add depth, import ROS bags")
    commands = data.add_subparsers(dest="data_command", required=True)

    check = commands.add_parser("check", help="validate a dataset folder; exits 1 and lists every problem if invalid")
    check.add_argument("dir", help="dataset folder (one sub-folder per trajectory)")
    check.add_argument("--split", help="split folder with traj_names.txt (default: every sub-folder of DIR)")
    check.add_argument("--require-depth", action="store_true", help="every trajectory must have depth")
    check.set_defaults(func=_check)

    split = commands.add_parser("split", help="seeded train/test split, like the public data_split.py")
    split.add_argument("dir", help="dataset folder")
    split.add_argument("--out", default="data_splits", help="writes OUT/NAME/{train,test}/traj_names.txt")
    split.add_argument("--name", help="dataset name (default: the folder's name)")
    split.add_argument("-s", "--split", type=float, default=0.8, help="fraction of trajectories for training")
    split.add_argument("--seed", type=int, default=0)
    split.add_argument("--force", action="store_true", help="replace an existing split (only folders holding just traj_names.txt)")
    split.set_defaults(func=_split)

    depth = commands.add_parser("add-depth", help="estimate depth for frames without it (Depth Anything, local model)")
    depth.add_argument("dir", help="dataset folder")
    depth.add_argument("--model", required=True, help="local folder of a transformers Depth Anything model")
    depth.add_argument("--batch-size", type=int, default=8)
    depth.add_argument("--device", default="cpu", help="torch device, e.g. cpu or cuda")
    depth.set_defaults(func=_add_depth)

    bag = commands.add_parser("import-bag", help="ROS 1 or ROS 2 bag -> one trajectory folder")
    bag.add_argument("bag", help="a ROS 1 .bag file or a ROS 2 bag folder")
    bag.add_argument("out", help="dataset folder to write the trajectory into")
    bag.add_argument("--image-topic", required=True)
    bag.add_argument("--odom-topic", required=True)
    bag.add_argument("--depth-topic")
    bag.add_argument("--rate", type=float, default=4.0, help="sampling rate in Hz (default 4, as process_bags)")
    bag.add_argument("--name", help="trajectory name (default: the bag's name)")
    bag.add_argument("--force", action="store_true", help="replace an existing trajectory folder of that name (only one dcling wrote)")
    bag.set_defaults(func=_import_bag)
