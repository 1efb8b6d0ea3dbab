"""`vggtface bench frames`: the frames stage on the development data, and contact sheets of the crops.

    vggtface bench frames [--sheets DIR] [--repeat N]

Rows: frames + crop of the 16 NeRSemble photos (centre and face crops) and 16 frames sampled
from the 128-frame clip (window middles, sharpest-in-window, face crop). Needs the shared
development data (VGGTFACE_SHARED, default ../shared).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from vggtface.registry import load


def shared_root() -> Path:
    """The development data: $VGGTFACE_SHARED, default ``shared`` beside the checkout."""
    return Path(os.environ.get("VGGTFACE_SHARED", Path(__file__).resolve().parents[3] / "shared")).resolve()


def contact_sheet(images: np.ndarray, labels: list[str], cols: int = 4, tile: int = 256) -> np.ndarray:
    """Tile images [V,S,S,3] into one RGB sheet with a label under each tile."""
    import cv2

    rows = (len(images) + cols - 1) // cols
    pad = 22
    sheet = np.full((rows * (tile + pad), cols * tile, 3), 255, dtype=np.uint8)
    for i, img in enumerate(images):
        r, c = divmod(i, cols)
        small = cv2.resize(img, (tile, tile), interpolation=cv2.INTER_AREA)
        y, x = r * (tile + pad), c * tile
        sheet[y : y + tile, x : x + tile] = small
        cv2.putText(
            sheet, labels[i][:34], (x + 4, y + tile + 16), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1, cv2.LINE_AA
        )
    return sheet


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="vggtface bench frames", description=__doc__.splitlines()[0])
    ap.add_argument("--sheets", default="", help="folder for crops_nersemble.png and crops_video.png")
    ap.add_argument("--repeat", type=int, default=3, help="runs per row (the best is reported)")
    args = ap.parse_args(argv)

    root = shared_root()
    photos, video = root / "data" / "nersemble_example1", root / "data" / "video" / "ex1.mp4"
    plugin = load("frames", "auto")
    rows = [
        ("nersemble_example1 (16 photos)", "crop=center", dict(input=str(photos), crop="center")),
        ("nersemble_example1 (16 photos)", "crop=face", dict(input=str(photos), crop="face")),
        ("ex1.mp4 (128 frames) -> 16", "crop=center", dict(input=str(video), crop="center")),
        ("ex1.mp4 (128 frames) -> 16", "crop=center sharpest", dict(input=str(video), crop="center", sharpest=True)),
        ("ex1.mp4 (128 frames) -> 16", "crop=face", dict(input=str(video), crop="face")),
    ]
    results = {}
    print(f"{'input':34s} {'settings':22s} {'views':>5s} {'S':>5s} {'faces':>6s} {'best s':>8s} {'mean s':>8s}")
    for label, settings, kw in rows:
        times = []
        for _ in range(max(1, args.repeat)):
            t = time.perf_counter()
            res = plugin.run({}, plugin.Params(**kw))
            times.append(time.perf_counter() - t)
        results[(label, settings)] = res
        faces = res.attrs.get("faces_found")
        n = res.arrays["images"].shape[0]
        tried = n + len(res.attrs.get("dropped", []))
        face_text = "" if faces is None else f"{faces}/{tried}"
        print(
            f"{label:34s} {settings:22s} {n:5d} {res.arrays['images'].shape[1]:5d} "
            f"{face_text:>6s} "
            f"{min(times):8.3f} {sum(times) / len(times):8.3f}"
        )
    if args.sheets:
        import cv2

        out = Path(args.sheets)
        out.mkdir(parents=True, exist_ok=True)
        for name, key in (("crops_nersemble.png", rows[1]), ("crops_video.png", rows[4])):
            res = results[(key[0], key[1])]
            labels = []
            for src, face in zip(res.attrs["sources"], res.attrs.get("faces", [None] * len(res.attrs["sources"]))):
                s = f"#{src['index']} t={src['time']:.2f}" if isinstance(src, dict) else Path(src).stem
                labels.append(f"{s} {face['detector'] if face else 'no face'}")
            sheet = contact_sheet(res.arrays["images"], labels)
            cv2.imwrite(str(out / name), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
            print("wrote", out / name)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
