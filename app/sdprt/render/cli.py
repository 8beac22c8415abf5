"""`sdprt render INPUT --out PNG`: one picture, headless (EGL)."""

from __future__ import annotations

import math
import time
from pathlib import Path

from ..cli import UserError
from .renderer import MODES


def add_parser(sub):
    p = sub.add_parser("render", help="render a mesh or scene to a PNG, headless",
                       description="Render a mesh (or a scene, by file or name) to a PNG with AO or SDPRT "
                                   "shading, headless through EGL. The model stands on a ground plane that "
                                   "receives its occlusion.")
    p.add_argument("input", nargs="?", default=None,
                   help="mesh file (any format trimesh reads) or scene; default: the built-in default scene")
    p.add_argument("--out", required=True, help="PNG file to write")
    p.add_argument("--size", default="960x720", help="image size WxH (default 960x720)")
    p.add_argument("--mode", default="diffuse", choices=MODES, help="shading mode (default diffuse)")
    p.add_argument("--env", default=None,
                   help="environment: sky, sky:ELEV,AZ, constant, constant:R,G,B or an .hdr/.exr map (default sky)")
    p.add_argument("--light-rotation", type=float, default=0.0, metavar="DEG",
                   help="rotate the environment about +Y by DEG degrees")
    p.add_argument("--light-tilt", type=float, default=0.0, metavar="DEG", help="tilt the environment about +X")
    p.add_argument("--t", type=int, default=21, help="spherical design strength t (default 21, N = 243)")
    p.add_argument("--backend", default="sweep", help="visibility backend: sweep (default), cpu, brute, cuda, gl-depth, auto")
    p.add_argument("--max-distance", type=float, default=math.inf, help="AO ray length (default unbounded)")
    p.add_argument("--exposure", type=float, default=0.85, help="exposure multiplier (default 0.85)")
    p.add_argument("--node", type=int, default=0, help="node shown by --mode visibility")
    p.add_argument("--yaw", type=float, default=None, help="camera yaw in degrees about +Y")
    p.add_argument("--pitch", type=float, default=None, help="camera pitch in degrees")
    p.add_argument("--no-plane", action="store_true", help="no ground plane under a mesh")
    p.add_argument("--no-cache", action="store_true", help="do not read or write the bake cache")
    return p


def parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(s) for s in text.lower().split("x"))
    except ValueError:
        raise UserError(f"--size {text!r}: expected WxH, e.g. 640x480") from None
    if not (1 <= w <= 16384 and 1 <= h <= 16384):
        raise UserError(f"--size {text!r}: width and height must be between 1 and 16384")
    return w, h


def run(args) -> int:
    from PIL import Image

    from .session import RenderSession

    size = parse_size(args.size)
    out = Path(args.out)
    if out.suffix.lower() != ".png":
        raise UserError(f"--out {out}: expected a .png file")
    if not out.parent.exists():
        raise UserError(f"--out {out}: folder {out.parent} does not exist")
    t0 = time.perf_counter()
    s = RenderSession.headless(args.input, t=args.t, backend=args.backend, max_distance=args.max_distance,
                               env=args.env, plane=not args.no_plane, use_cache=not args.no_cache)
    s.bake()
    r = s.renderer
    r.mode, r.exposure, r.debug_node = args.mode, args.exposure, args.node
    r.set_light_rotation(args.light_rotation, args.light_tilt)
    cam = s.default_camera(size[0] / size[1])
    if args.yaw is not None:
        cam.yaw = args.yaw
    if args.pitch is not None:
        cam.pitch = args.pitch
    target = s.offscreen(size)
    r.render(cam, target)
    Image.fromarray(target.read()).save(out)
    t2 = time.perf_counter()
    how = "from cache" if s.bake_from_cache else f"{s.bake_seconds:.2f} s"
    print(f"wrote {out} ({size[0]}x{size[1]}, {args.mode}, {s.stage.n_vertices} vertices, N = {len(s.points)}; "
          f"bake {how}, total {t2 - t0:.2f} s)")
    return 0
