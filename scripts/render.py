"""Draw a run folder again: world.png and, with --animate, episode.mp4 (ffmpeg) or episode.gif.

    python scripts/render.py runs/main                      # world.png: start and final state
    python scripts/render.py runs/main --animate            # + episode.mp4 (episode.gif without ffmpeg)
    python scripts/render.py runs/main --step 40 --robot 3  # start and step 40, robot 3's own view

Any finished (or interrupted) run folder of scripts/launch_swarm.py or scripts/run_episode.py: both
leave config.toml (the resolved config; its seed gives the fields) and episode_exact.jsonl (per
step: normalised costs, lambda, positions, live robots; full float64).  Drawing is
world_sim/render.py.  world.png shows, side by side, the start and the drawn step (phi_lambda with
that step's lambda, exact Voronoi cells, communication graph, robots, trajectories), below them each
field and one robot's own view: its observed map (replayed from its recorded positions), its local
crop and the LPAC CNN input.  The animation puts the map beside the per-field normalised costs and
their max.  --start draws state 0 from config.toml alone (the scenario of its seed: fields, starts,
lambda(0)); the launcher does that before its nodes run.

Every option and file is checked before anything is written; a bad one is one line on stderr and
exit code 2.
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from world_sim import render  # noqa: E402
from world_sim.config import Config  # noqa: E402


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir", metavar="RUN_DIR", help="run folder (config.toml, episode_exact.jsonl)")
    ap.add_argument("--animate", action="store_true", help="also write episode.mp4 (ffmpeg) or episode.gif")
    ap.add_argument("--step", type=int, default=None, help="draw this step beside the start, animate up to it "
                                                           "(default: the last recorded)")
    ap.add_argument("--robot", type=int, default=0, help="robot whose own view is drawn (default 0)")
    ap.add_argument("--start", action="store_true", help="state 0 from config.toml alone (no records needed)")
    ap.add_argument("--format", default="auto", choices=render.FORMATS,
                    help="animation: auto = mp4 when ffmpeg is on PATH, else gif")
    ap.add_argument("--fps", type=float, default=10.0, help="animation frames per second")
    ap.add_argument("--every", type=int, default=None,
                    help=f"one frame every K steps (default: at most {render.MAX_FRAMES} frames)")
    ap.add_argument("--dpi", type=int, default=100, help="world.png resolution (12 in wide)")
    ap.add_argument("--palette", action="store_true",
                    help="world.png in 256 colours: about 2.5x smaller, slight banding (docs/img/world.png)")
    ap.add_argument("--no-progress", action="store_true")
    return ap


def start_scene(cfg: Config, title: str = "") -> render.Scene:
    """State 0 of the run a config describes, as world_sim and the in-process episode start it: the
    scenario of its seed, J(0) / J_ref over every robot, the dual's initial lambda."""
    from dual_coordinator.dual import DualState
    from world_sim.scenario import EpisodeSetup
    from world_sim.stepper import WorldStepper
    setup = EpisodeSetup.make(cfg)
    stepper = WorldStepper.from_setup(setup)
    m = setup.world.fields.shape[0]
    lam = DualState(cfg, m, setup.thresholds).field_weights()
    run = render.RunRecords(cfg, stepper.normalised(stepper.raw_costs_0)[None], lam[None], setup.start_m[None],
                            np.ones((1, cfg.robots.num_robots), bool), title)
    return render.Scene(run, setup.world.fields, setup.thresholds)


def _perception():
    from robot_node.perception import perception_input
    return perception_input


def frame_bar(frames, description: str):
    """The tqdm bar over an animation's frames."""
    from tqdm import tqdm
    return tqdm(frames, desc=description, unit="frame")


def _check_writable(folder: Path) -> None:
    try:          # a real write: access() says yes to root even on a read-only file system
        tempfile.TemporaryFile(dir=folder).close()
    except OSError as exc:
        raise render.RenderError(f"'{folder}' is not writable ({exc.strerror})") from None


def check(args) -> render.RunRecords | Config:
    """Every option and file, nothing written: the records (--start: the config)."""
    run_dir = Path(args.run_dir)
    if args.start and (args.animate or args.step is not None):
        raise render.RenderError("--start draws state 0 only: no --animate or --step with it")
    if not (args.fps > 0 and args.fps < float("inf")):
        raise render.RenderError(f"--fps must be a positive number, got {args.fps}")
    if args.every is not None and args.every < 1:
        raise render.RenderError(f"--every must be >= 1, got {args.every}")
    if not 10 <= args.dpi <= 600:
        raise render.RenderError(f"--dpi must be in 10..600, got {args.dpi}")
    if args.start:
        loaded = render.read_config(run_dir)
        n = loaded.robots.num_robots
    else:
        loaded = render.load_run(run_dir)
        n = loaded.num_robots
        if args.step is not None and not 0 <= args.step <= loaded.last_step:
            raise render.RenderError(f"--step {args.step} is not in the records (0..{loaded.last_step})")
    if not 0 <= args.robot < n:
        raise render.RenderError(f"--robot {args.robot} is not in the run (0..{n - 1})")
    if args.animate:
        render.choose_format(args.format)
    _check_writable(run_dir)
    return loaded


def to_palette(png: Path) -> Path:
    """Rewrite a PNG with a 256-colour palette (median cut), in place."""
    from PIL import Image
    with Image.open(png) as im:
        small = im.convert("RGB").quantize(256)
    tmp = png.with_name(f".{png.stem}.tmp{png.suffix}")
    small.save(tmp, optimize=True)
    os.replace(tmp, png)
    return png


def render_folder(run_dir: str | Path, animate: bool = False, step: int | None = None, robot: int = 0,
                  fmt: str = "auto", fps: float = 10.0, every: int | None = None, dpi: int = 100,
                  progress: bool = True, run: render.RunRecords | None = None, palette: bool = False) -> dict:
    """world.png (start and ``step`` side by side) and, with ``animate``, the animation up to ``step``."""
    run_dir = Path(run_dir)
    run = render.load_run(run_dir) if run is None else run
    step = run.last_step if step is None else step
    scene = render.Scene.from_config(run)
    steps = [0, step] if step > 0 else [0]
    world = render.save_world(run_dir / render.WORLD_FILE, scene, steps, robot, _perception(), dpi)
    out = {"steps": step, "world": str(to_palette(world) if palette else world)}
    if animate:
        path = render.animate(run_dir, scene, fmt, fps, every, step, progress=frame_bar if progress else None)
        out |= {"animation": str(path), "frames": len(render.frame_steps(step, every))}
    return out


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        loaded = check(args)
        if args.start:
            run_dir = Path(args.run_dir)
            title = f"{render.run_title(run_dir, loaded)}: the start"
            path = render.save_world(run_dir / render.WORLD_FILE, start_scene(loaded, title), [0],
                                     args.robot, _perception(), args.dpi)
            result = {"steps": 0, "world": str(to_palette(path) if args.palette else path)}
        else:
            result = render_folder(args.run_dir, args.animate, args.step, args.robot, args.format, args.fps,
                                   args.every, args.dpi, not args.no_progress, loaded, args.palette)
    except render.RenderError as exc:
        print(f"render: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    print(" ".join(f"{k}={v}" for k, v in result.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
