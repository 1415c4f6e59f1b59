"""``vantage world ...``: look at the worlds without flying.

* ``vantage world sheet --out out/contact_sheet.png`` — a contact sheet of
  renders from the train and eval worlds: overview, each class near and far,
  occluded targets, children, walking persons, each car style, with the
  ground-truth visible boxes drawn.
* ``vantage world info --world eval --world-seed 3`` — what a layout holds (JSON).
* ``vantage world render --eye -20 5 -6 --target 0`` — one teleport view to a PNG,
  with its ground truth printed as JSON lines.
* ``vantage world stream --world train`` — stream a camera orbiting a target
  over UDP (the SITL's format and port), to try ``vantage view`` with.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import time

import numpy as np
from PIL import Image, ImageDraw

from flightsim.world.scene import Render, Target, World
from vantage_shared.camera_model import DEFAULT_VIDEO_PORT, CameraPose
from vantage_shared.camera_stream import FrameSender, encode_frame

CELL_CAPTION_PX = 14


def setup(parser: argparse.ArgumentParser):
    sub = parser.add_subparsers(dest="world_cmd", metavar="ACTION", required=True)
    s = sub.add_parser("sheet", help="write a contact sheet PNG of train and eval renders")
    s.add_argument("--out", default="out/contact_sheet.png", help="PNG to write")
    s.add_argument("--worlds", nargs="+", default=["train", "eval"],
                   help="world names or YAML paths")
    s.add_argument("--world-seed", type=int, default=1, help="layout seed (default 1)")
    r = sub.add_parser("render", help="render one view (teleport) to a PNG, boxes drawn")
    r.add_argument("--world", default="train",
                   help="configs/worlds/NAME.yaml or a .yaml path (default train)")
    r.add_argument("--world-seed", type=int, default=1, help="layout seed (default 1)")
    r.add_argument("--eye", type=float, nargs=3, required=True, metavar=("N", "E", "D"),
                   help="camera position, local NED, m (D negative = up)")
    r.add_argument("--look-at", type=float, nargs=3, metavar=("N", "E", "D"),
                   help="point to look at (default: target --target)")
    r.add_argument("--target", type=int, default=0, help="target id to look at")
    r.add_argument("--out", default="out/render.png", help="PNG to write")
    i = sub.add_parser("info", help="print a layout's contents as JSON")
    i.add_argument("--world", default="train",
                   help="configs/worlds/NAME.yaml or a .yaml path (default train)")
    i.add_argument("--world-seed", type=int, default=1, help="layout seed (default 1)")
    st = sub.add_parser("stream", help="stream a camera orbiting a target (UDP frames)")
    st.add_argument("--world", default="train",
                    help="configs/worlds/NAME.yaml or a .yaml path (default train)")
    st.add_argument("--world-seed", type=int, default=1, help="layout seed (default 1)")
    st.add_argument("--host", default="127.0.0.1", help="where to send the frames")
    st.add_argument("--port", type=int, default=DEFAULT_VIDEO_PORT, help="its UDP port")
    st.add_argument("--seconds", type=float, default=30.0, help="how long (wall)")
    st.add_argument("--radius", type=float, default=15.0, help="orbit radius, m")
    st.add_argument("--altitude", type=float, default=6.0, help="orbit altitude, m")
    return run


def run(args: argparse.Namespace) -> int:
    if args.world_cmd == "sheet":
        path = contact_sheet(args.out, args.worlds, args.world_seed)
        print(path)
    elif args.world_cmd == "render":
        with World.load(args.world, args.world_seed) as w:
            if args.look_at is None and not 0 <= args.target < len(w.targets):
                raise ValueError(f"--target {args.target}: the world has {len(w.targets)} targets")
            aim = args.look_at or w.targets[args.target].center_ned_m
            shot = w.render(CameraPose.look_at(args.eye, aim))
            buf = io.BytesIO()
            caption = f"{w.config.name} #{w.seed} eye {tuple(args.eye)}"
            _annotate(shot, caption, None).save(buf, "PNG")
            from vantage_shared.artifacts import write_bytes_atomic

            print(write_bytes_atomic(args.out, buf.getvalue()))
            for t in shot.targets:
                print(json.dumps({"id": t.target_id, "class": t.cls, "bbox_xyxy": t.bbox_xyxy,
                                  "visible_fraction": round(t.visible_fraction, 3),
                                  "truncated": t.truncated,
                                  "in_frame_fraction": (None if t.in_frame_fraction is None
                                                        else round(t.in_frame_fraction, 3)),
                                  "distance_m": round(t.distance_m, 1)}))
    elif args.world_cmd == "info":
        with World.load(args.world, args.world_seed) as w:
            info = w.summary()
            info["targets"] = [{"id": t.target_id, "class": t.cls, "style": t.style,
                                "center_ned_m": [round(x, 2) for x in t.center_ned_m],
                                "size_m": [round(x, 2) for x in t.size_m]} for t in w.targets]
            print(json.dumps(info, indent=1))
    elif args.world_cmd == "stream":
        stream_orbit(args.world, args.world_seed, args.host, args.port, args.seconds,
                     args.radius, args.altitude)
    return 0


# ---------------------------------------------------------------- contact sheet


def _view(target: Target, radius: float, bearing: float, up: float) -> CameraPose:
    c = target.center_ned_m
    return CameraPose.look_at((c[0] + radius * math.cos(bearing),
                               c[1] + radius * math.sin(bearing), -up), c)


def _annotate(shot: Render, caption: str, focus: int | None) -> Image.Image:
    img = Image.fromarray(shot.image)
    d = ImageDraw.Draw(img)
    for t in shot.targets:
        if t.bbox_xyxy is None:
            continue
        color = (255, 230, 0) if t.target_id == focus else (
            (255, 80, 80) if t.cls == "car" else (80, 200, 255))
        x1, y1, x2, y2 = t.bbox_xyxy
        d.rectangle((x1, y1, x2 - 1, y2 - 1), outline=color)
    cell = Image.new("RGB", (img.width, img.height + CELL_CAPTION_PX), (20, 20, 20))
    cell.paste(img, (0, CELL_CAPTION_PX))
    ImageDraw.Draw(cell).text((3, 1), caption, fill=(235, 235, 235))
    return cell


def _truth_of(shot: Render, target_id: int):
    return next((t for t in shot.targets if t.target_id == target_id), None)


def sheet_cells(world: World, label: str) -> list[Image.Image]:
    """The renders of one world: a list of captioned cells."""
    cells = []
    rng = np.random.default_rng(world.seed)

    def add(pose: CameraPose, caption: str, focus: int | None = None) -> Render:
        shot = world.render(pose)
        t = _truth_of(shot, focus) if focus is not None else None
        if t is not None:
            caption += f" | {t.distance_m:.0f} m, visible {t.visible_fraction:.2f}"
        cells.append(_annotate(shot, f"{label}: {caption}", focus))
        return shot

    def clear_view(t: Target, radius: float, up: float) -> CameraPose:
        """Of six bearings, the one that sees most of ``t``."""
        best = (-1.0, None)
        for _ in range(6):
            pose = _view(t, radius, rng.uniform(0, 2 * math.pi), up)
            tr = _truth_of(world.render(pose), t.target_id)
            frac = tr.visible_fraction if tr is not None else 0.0
            if frac > best[0]:
                best = (frac, pose)
        return best[1]

    add(CameraPose.look_at((-35.0, -30.0, -22.0), (5.0, 5.0, 0.0)), "overview from 22 m up")
    cars = [t for t in world.targets if t.cls == "car"]
    persons = [t for t in world.targets if t.cls == "person"]
    for style in sorted({t.style for t in cars}):
        t = next(c for c in cars if c.style == style)
        add(clear_view(t, 9.0, 3.5), f"car {style}, near", t.target_id)
    if cars:
        add(clear_view(cars[0], 55.0, 12.0), "car far", cars[0].target_id)
    kinds = [("child", [p for p in persons if p.size_m[2] < 1.4]),
             ("walking person", [p for p in persons if p.style == "walking"]),
             ("standing person", [p for p in persons if p.style == "standing"])]
    for name, group in kinds:
        if group:
            add(clear_view(group[0], 6.0, 2.5), f"{name}, near", group[0].target_id)
    if persons:
        add(clear_view(persons[0], 40.0, 8.0), "person far", persons[0].target_id)
    # occluded: for each target, the bearing with the lowest visible fraction > 0.05
    found = []
    for t in world.targets:
        best = None
        for k in range(8):
            pose = _view(t, 12.0 if t.cls == "car" else 8.0, k * math.pi / 4, 2.0)
            tr = _truth_of(world.render(pose), t.target_id)
            if tr is not None and 0.05 < tr.visible_fraction < 0.75 and (
                    best is None or tr.visible_fraction < best[0]):
                best = (tr.visible_fraction, pose)
        if best:
            found.append((t, best[1]))
    for cls in ("car", "person"):
        for t, pose in [f for f in found if f[0].cls == cls][:2]:
            add(pose, f"{cls} occluded", t.target_id)
    return cells


def contact_sheet(out: str, worlds: list[str], seed: int, columns: int = 4) -> str:
    cells = []
    for name in worlds:
        with World.load(name, seed) as w:
            cells += sheet_cells(w, f"{w.config.name} #{seed}")
    cw, ch = cells[0].size
    rows = -(-len(cells) // columns)
    sheet = Image.new("RGB", (columns * cw, rows * ch), (0, 0, 0))
    for i, cell in enumerate(cells):
        sheet.paste(cell, ((i % columns) * cw, (i // columns) * ch))
    buf = io.BytesIO()
    sheet.save(buf, "PNG")
    from vantage_shared.artifacts import write_bytes_atomic

    return str(write_bytes_atomic(out, buf.getvalue()))


# ---------------------------------------------------------------- demo stream


def stream_orbit(world_name: str, seed: int, host: str, port: int, seconds: float,
                 radius: float, altitude: float, fps: float = 30.0) -> None:
    """Orbit the first target at ``radius`` m, ``altitude`` m up, in real time."""
    with World.load(world_name, seed) as w:
        target = w.targets[0]
        sender = FrameSender([(host, port)])
        print(f"streaming {world_name} #{seed} to udp://{host}:{port} for {seconds:.0f} s")
        t0 = time.monotonic()
        k = 0
        try:
            while (now := time.monotonic() - t0) < seconds:
                t_frame = k / fps
                if now < t_frame:
                    time.sleep(t_frame - now)
                pose = _view(target, radius, 0.3 * t_frame, altitude)
                shot = w.render(pose, ground_truth=False)
                sender.send(k, encode_frame(k, int(t_frame * 1e6), pose, shot.intrinsics,
                                            shot.image, w.camera.stream_encoding,
                                            w.camera.jpeg_quality))
                k += 1
        finally:
            sender.close()
