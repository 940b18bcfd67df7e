"""``hclm-import-umi``: UMI replay buffers into the dual-robot LeRobotDataset v3 (and back).

Import (default): each ``--input`` buffer (UMI's ``dataset.zarr.zip``) becomes episodes of one new
dataset at ``--root``, in the schema ``hclm-record`` writes: gripper ``robot0`` -> robot 1 and
``robot1`` -> robot 2 (``--robot-map``); TCP poses -> EE poses, levelled with the map's gravity
direction (the buffer's, else ``--gravity``, else -z); resampled from ``--fps-in`` (the buffer's
rate if it has one, else 60 Hz) to 20 Hz (linear positions, slerp orientations, nearest images
resized to ``--camera-size``); gripper width -> gripper state/command
``c = clip((open - w) / (open - closed), 0, 1)``; BW with T_ref = robot 1's base at the first frame,
or, without bases in the buffer, the level base implied by robot 1's first gripper pose through the
nominal gripper-in-base transform; W copies; hclm-record's 4 Hz low-pass; no environment state.
The dataset appears at ``--root`` only once it is complete.

Export (``--export-to BUFFER``): the dataset at ``--root`` becomes a UMI-layout replay buffer;
``--remove-bases`` leaves the robots' bases out, as a handheld recording would.

Examples:
    hclm-import-umi --input session/dataset.zarr.zip --root data/umi_cups --repo-id local/umi_cups --json
    hclm-import-umi --root data/carrying --repo-id local/hclm_carrying --export-to carrying.zarr.zip --remove-bases
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hclm_lerobot.errors import HclmError
from hclm_lerobot.scripts._cli import add_json_option, emit

INTERRUPTED_EXIT_CODE = 130


def _floats3(text: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(x) for x in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3:
        raise argparse.ArgumentTypeError(f"{text!r}: give the gravity direction as x,y,z in the map frame, e.g. 0,0,-1")
    return values  # type: ignore[return-value]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hclm-import-umi", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--root", type=Path, required=True, help="the LeRobotDataset: created by an import (new or empty), read by an export")
    p.add_argument("--repo-id", required=True, help="dataset repo id, e.g. local/umi_cups")
    imp = p.add_argument_group("import")
    imp.add_argument("--input", type=Path, action="append", default=[], metavar="BUFFER",
                     help="UMI replay buffer (dataset.zarr.zip or .zarr directory); repeat to concatenate several")
    imp.add_argument("--robot-map", default="0:1,1:2", help="buffer gripper -> robot (1 or 2), e.g. 0:1,1:2 or 1:1,0:2")
    imp.add_argument("--fps-in", type=float, default=None,
                     help="the buffer's frame rate [Hz] when it does not store one (default 60, UMI's GoPro rate)")
    imp.add_argument("--gravity", type=_floats3, default=None, metavar="X,Y,Z",
                     help="gravity direction in the map frame (default: the buffer's, else 0,0,-1)")
    imp.add_argument("--camera-size", type=int, default=128, help="wrist image height = width [px]")
    imp.add_argument("--video", action=argparse.BooleanOptionalAction, default=True, help="store wrist cameras as MP4 (else PNG)")
    imp.add_argument("--lowpass-cutoff-hz", type=float, default=None,
                     help="demonstration low-pass cut-off [Hz] (default: hclm-record's 4 Hz)")
    imp.add_argument("--no-lowpass", action="store_true", help="no low-pass (data already filtered, e.g. an export of a recording)")
    imp.add_argument("--gripper-open-width-m", type=float, default=None, help="width that maps to gripper 0 (open) [m] (default 0.08)")
    imp.add_argument("--gripper-closed-width-m", type=float, default=None, help="width that maps to gripper 1 (closed) [m] (default 0)")
    imp.add_argument("--gripper-closed-below-m", type=float, default=None,
                     help="binary gripper instead: closed (1) where the width is below this [m]")
    imp.add_argument("--task", default=None, help="task name of every episode (default: the buffer's, else 'umi')")
    exp = p.add_argument_group("export")
    exp.add_argument("--export-to", type=Path, default=None, metavar="BUFFER",
                     help="write the dataset at --root as a UMI replay buffer (*.zarr.zip) instead of importing")
    exp.add_argument("--remove-bases", action="store_true", help="leave the robots' base poses out (a handheld recording)")
    exp.add_argument("--no-actions", action="store_true", help="leave the commanded targets out (UMI's own keys only)")
    exp.add_argument("--episodes", default=None, help="episodes to export, e.g. 0-24 or 0,3,5 (default: all)")
    exp.add_argument("--codec", choices=("jpegxl", "raw"), default=None, help="image codec (default jpegxl, UMI's)")
    p.add_argument("--no-images", action="store_true", help="no wrist images (import or export)")
    add_json_option(p)
    return p


def _gripper(args):
    from hclm_lerobot.datasets.umi import GripperWidthMap

    kwargs = {}
    if args.gripper_open_width_m is not None:
        kwargs["open_width_m"] = args.gripper_open_width_m
    if args.gripper_closed_width_m is not None:
        kwargs["closed_width_m"] = args.gripper_closed_width_m
    if args.gripper_closed_below_m is not None:
        kwargs["closed_below_m"] = args.gripper_closed_below_m
    return GripperWidthMap(**kwargs)


def _export(args, parser) -> dict:
    from hclm_lerobot.datasets.umi import UmiExportConfig, export_umi, parse_episodes

    if args.input:
        parser.error("--export-to reads the dataset at --root; drop --input")
    kwargs = {} if args.codec is None else {"codec": args.codec}
    cfg = UmiExportConfig(
        root=args.root, repo_id=args.repo_id, output=args.export_to, remove_bases=args.remove_bases,
        include_actions=not args.no_actions, use_images=not args.no_images, gripper=_gripper(args),
        episodes=None if args.episodes is None else parse_episodes(args.episodes), **kwargs,
    )  # fmt: skip
    return export_umi(cfg)


def _import(args, parser) -> dict:
    from hclm_lerobot.datasets.umi import DEMO_LOWPASS_CUTOFF_HZ, UmiImportConfig, import_umi, parse_robot_map

    if not args.input:
        parser.error("give --input BUFFER to import (or --export-to BUFFER to export)")
    if args.no_lowpass and args.lowpass_cutoff_hz is not None:
        parser.error("give --no-lowpass or --lowpass-cutoff-hz, not both")
    cfg = UmiImportConfig(
        inputs=tuple(args.input), root=args.root, repo_id=args.repo_id, robot_map=parse_robot_map(args.robot_map),
        fps_in_hz=args.fps_in, gravity_map=args.gravity, camera_size=args.camera_size, use_images=not args.no_images,
        use_videos=args.video, gripper=_gripper(args), task=args.task,
        lowpass_cutoff_hz=None if args.no_lowpass else (DEMO_LOWPASS_CUTOFF_HZ if args.lowpass_cutoff_hz is None else args.lowpass_cutoff_hz),
    )  # fmt: skip
    return import_umi(cfg, progress=True).as_dict()


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        result = _export(args, parser) if args.export_to is not None else _import(args, parser)
    except HclmError as exc:
        print(f"hclm-import-umi: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("hclm-import-umi: interrupted; nothing was written", file=sys.stderr)
        return INTERRUPTED_EXIT_CODE
    emit(result, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
