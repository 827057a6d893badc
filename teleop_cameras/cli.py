"""`teleop camera calibrate`: a checkerboard walk-through for a stereo fisheye pair,
from the live cameras or from saved image pairs, saved as a versioned calibration file."""

from __future__ import annotations

import sys
from pathlib import Path


def _cmd_calibrate(args) -> int:
    import cv2
    import numpy as np
    from tqdm import tqdm

    from teleop_cameras.calibration import CalibrationError, calibrate_pair
    from teleop_cameras.walkthrough import ViewCollector, board_points, image_pairs, live_pairs

    cols, rows = (int(v) for v in args.board.lower().split("x"))
    pairs = image_pairs(Path(args.images)) if args.images else live_pairs(args.source, args.seconds)
    collector = None
    last = None
    with tqdm(total=args.views, desc="views kept", unit="view") as bar:
        for left, right in pairs:
            if left is None or right is None:
                continue
            if collector is None:
                collector = ViewCollector((cols, rows), (left.shape[1], left.shape[0]))
            said = collector.offer(left, right)
            last = (left, right)
            bar.set_postfix_str(f"coverage {100 * collector.coverage():.0f}%; {said}")
            bar.n = len(collector.left)
            bar.refresh()
            if len(collector.left) >= args.views and collector.coverage() >= args.coverage:
                break
    if collector is None or last is None:
        print("teleop camera calibrate: no images", file=sys.stderr)
        return 1
    if args.preview:
        Path(args.preview).parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(args.preview, collector.preview(*last))
    obj = [board_points(cols, rows, args.square)] * len(collector.left)
    try:
        calib = calibrate_pair(obj, collector.left, collector.right, collector.image_size)
    except CalibrationError as e:
        print(f"teleop camera calibrate: {e}", file=sys.stderr)
        return 1
    calib.save(Path(args.out))
    for name, eye in (("left", calib.left), ("right", calib.right)):
        cx, cy = eye.principal_point
        print(
            f"{name}: f {eye.focal:.1f} px, centre ({cx:.1f}, {cy:.1f}), "
            f"k {np.round(eye.D, 4).tolist()}, RMS {eye.rms:.2f} px"
        )
    print(
        f"pair: {calib.views} views, coverage {100 * collector.coverage():.0f}%, RMS {calib.rms:.2f} px, "
        f"baseline {1e3 * calib.baseline:.1f} mm, eyes {calib.eye_rotation_deg:.2f} deg apart"
    )
    print(f"calibration written to {args.out}")
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("camera", help="the real stereo fisheye cameras: calibration")
    ps = p.add_subparsers(dest="camera_command", required=True, metavar="ACTION")
    cal = ps.add_parser(
        "calibrate",
        help="calibrate a stereo fisheye pair with a checkerboard",
        description="Show a checkerboard to both eyes, all over the image circle and tilted; each view "
        "seen whole by both eyes and unlike the ones kept is kept. Then each lens is fitted "
        "(OpenCV fisheye, Kannala-Brandt k1..k4) and the pair (rotation and baseline).",
    )
    src = cal.add_mutually_exclusive_group(required=True)
    src.add_argument("--source", help="the cameras: v4l2:/dev/video0,/dev/video2, sbs:/dev/video0 or file:PATH")
    src.add_argument("--images", help="a folder of left_*.png / right_*.png pairs, or side-by-side images")
    cal.add_argument("--board", default="9x6", help="inner corners, columns x rows")
    cal.add_argument("--square", type=float, default=0.04, help="square size, m")
    cal.add_argument("--views", type=int, default=20, help="views to keep")
    cal.add_argument("--coverage", type=float, default=0.6, help="share of the image circle to cover before stopping")
    cal.add_argument("--seconds", type=float, default=300.0, help="live: give up after this long")
    cal.add_argument("--preview", default=None, help="write the corners found over the last pair here (PNG)")
    cal.add_argument("--out", required=True, help="the calibration file to write (JSON)")
    cal.set_defaults(func=_cmd_calibrate)
