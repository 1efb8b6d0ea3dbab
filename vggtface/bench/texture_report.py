"""`vggtface bench texture-report`: the texture stage and the report (seconds, sizes), the bake's PSNR.

Seconds of the texture stage and of `vggtface report`, file sizes, and the bake's PSNR against a
known texture.

    vggtface bench texture-report [--template flame-face|procedural] [--views 16]
        [--size 2048] [--out /tmp/vggtface-bench-texture] [--repeat 3]

1. A synthetic capture (16 views, 518 px) through the pipeline with the oracle backbone and UV
   (the real geometry stages), then ``--repeat`` forced runs of the texture stage at ``--size``:
   median wall and CPU seconds of the stage (as the runner records them) and of each bake step,
   and the sizes of texture.png, mesh.glb and mesh.obj.
2. ``--repeat`` runs of the report (``vggtface.report.write_report``): median wall and CPU seconds,
   page size.
3. The bake against a known texture: the capture's ground-truth mesh rendered unlit with a test
   texture and a different exposure per view (vggtface.synth.texture), baked with the true
   cameras at ``--size``: PSNR on the texels some view sees, the seen and filled shares.
Wall seconds depend on what else runs on the machine; CPU seconds less so.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from vggtface.artifacts import Workspace
from vggtface.demo import demo_config, make_synthetic_capture
from vggtface.pipeline import Pipeline
from vggtface.plugins.texture.bake import bake_texture
from vggtface.report import write_report
from vggtface.synth import load_capture
from vggtface.synth.texture import pattern_texture, render_textured


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="vggtface bench texture-report", description=__doc__.splitlines()[0])
    ap.add_argument("--template", default="flame-face")
    ap.add_argument("--views", type=int, default=16)
    ap.add_argument("--size", type=int, default=2048)
    ap.add_argument("--out", default="/tmp/vggtface-bench-texture")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)

    shared = Path(os.environ.get("VGGTFACE_SHARED", Path(__file__).resolve().parents[3] / "shared"))
    ply = shared / "data" / "flame_face" / "flame_face_template.ply"
    if args.template == "flame-face" and not ply.is_file():
        print(f"{ply} not found (set VGGTFACE_SHARED); use --template procedural", file=sys.stderr)
        return 2
    tcfg = {"plugin": "flame-face", "path": str(ply)} if args.template == "flame-face" else {"plugin": "procedural"}
    sets = [f"template.path={ply}"] if args.template == "flame-face" else []
    out = Path(args.out)
    cap_dir = out / f"capture-{args.template}-{args.views}"
    if not (cap_dir / "synthetic.npz").exists():
        make_synthetic_capture(cap_dir, template=args.template, template_sets=sets, views=args.views, seed=0)
    cfg = demo_config(cap_dir, tcfg, "typical", 0, [f"texture.size={args.size}"])
    pipe = Pipeline(out / f"ws-{args.template}-{args.views}", cfg)
    pipe.run()
    ws = pipe.workspace

    walls, cpus, steps = [], [], []
    for _ in range(args.repeat):
        c0 = time.process_time()
        pipe.run_stage("texture", force=True)
        cpus.append(time.process_time() - c0)
        art = ws.current("texture")
        walls.append(float(art.attrs["seconds"]))
        steps.append(art.attrs["timing_s"])
    art = ws.current("texture")
    rows = [("texture stage", statistics.median(walls), statistics.median(cpus))]
    print(f"\n{args.views} views, {args.template} template, texture {args.size}^2 "
          f"({art.attrs['texels_inside']} texels in the layout); medians of {args.repeat} runs\n")
    print(f"{'step':<22}{'wall s':>9}{'cpu s':>9}")
    print(f"{'-' * 40}")
    for name in steps[0]:
        print(f"  {name:<20}{statistics.median(s[name] for s in steps):>9.3f}{'':>9}")
    print(f"{'texture stage':<22}{rows[0][1]:>9.3f}{rows[0][2]:>9.3f}")

    rw, rc, info = [], [], {}
    for _ in range(args.repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        info = write_report(Workspace(ws.url), out / "report.html")
        rw.append(time.perf_counter() - t0)
        rc.append(time.process_time() - c0)
    print(f"{'report':<22}{statistics.median(rw):>9.3f}{statistics.median(rc):>9.3f}")
    print()
    for name, size in art.attrs["file_bytes"].items():
        print(f"  {name:<20}{size / 1e6:>9.2f} MB")
    print(f"  {'report.html':<20}{info['bytes'] / 1e6:>9.2f} MB ({info['images']} images)")

    cap = load_capture(cap_dir)
    truth = pattern_texture(args.size, seed=2)
    gains = np.random.default_rng(1).uniform(0.85, 1.15, cap.views)
    images = render_textured(cap, truth, gains)
    bake = bake_texture(cap.vertices_gt, cap.faces, cap.uvs, images, cap.extrinsic, cap.intrinsic,
                        cap.mask.astype(np.float32), size=args.size)
    seen = bake.views > 0
    d = bake.texture[seen].astype(np.float64) - truth[seen]
    psnr = 10 * np.log10(255.0**2 / np.mean(d * d))
    print(f"\nknown texture, true cameras: PSNR {psnr:.2f} dB on the seen texels; "
          f"seen {100 * bake.stats['seen_share']:.2f} %, filled {100 * bake.stats['filled_share']:.2f} %")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
