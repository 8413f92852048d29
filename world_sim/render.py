"""Pictures and animations of one run, drawn from its records (pure: no rclpy).

Both runners record the same rows per step: normalised costs J_m / J_ref, the field weights lambda
that hold from that step on, the robots' positions (m) and which robots are live.  ``RunRecords``
holds them, loaded from
  - an in-process episode's StepRecords (dual_coordinator/episode.py): ``RunRecords.from_steps``;
  - a run folder: ``load_run(run_dir)`` reads config.toml (the resolved config) and
    episode_exact.jsonl (full float64 rows), which the launcher's recorder node and
    scripts/run_episode.py both write.
The fields are not recorded: they are the scenario of the config's seed (``scenario.EpisodeSetup``),
so ``Scene.from_config`` draws them again, bit for bit what world_sim scored.

A ``Scene`` (records + fields) is drawn by one path whatever its source:
  - ``draw_map``: phi_lambda = sum_m lambda_m phi_m (lambda of the drawn step) as a heat map, the
    exact Voronoi cells of the live robots (``cells.voronoi_polygons``), the communication graph
    (``world.comm_adjacency``), the robots and their trajectories up to the step;
  - ``draw_field``: one field phi_m with the robots;
  - ``robot_view`` / ``draw_robot_view``: one robot's own observed map, its local crop and the CNN
    input.  Sensing is deterministic and noise-free, so replaying the robot's sensing at its
    recorded positions (the steps it was live) rebuilds exactly the maps it held.  The CNN input
    comes from a ``perception`` function the caller passes (robot_node.perception.perception_input:
    world_sim is the base package and imports no robot_node);
  - ``world_figure`` / ``save_world``: world.png, one map per given step (start and final side by
    side), the fields and the robot view at the last of them;
  - ``animate``: episode.mp4 (ffmpeg on PATH) or episode.gif (Pillow, through matplotlib), the map
    and the per-field cost curves beside it.
Every draw function returns its artists, so tests check the drawn data rather than pixels.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .cells import voronoi_polygons
from .config import Config, ConfigError, config_from_dict, read_toml
from .sensing import ObservationMaps, position_to_pixel, sense
from .world import comm_adjacency

CONFIG_FILE = "config.toml"
EXACT_FILE = "episode_exact.jsonl"
WORLD_FILE = "world.png"
FORMATS = ("auto", "mp4", "gif")
MAX_FRAMES = 250          # default frame budget of an animation: one frame every ceil(S / 250) steps


class RenderError(ValueError):
    """A run folder or a render option is unusable; one line naming the file or option."""


# ---- records ----------------------------------------------------------------------------------------

def exact_row(step: int, costs, lam, positions_m, live=None, run_id: int | None = None) -> str:
    """One line of episode_exact.jsonl (the recorder node's format; run_id only on the ROS stack)."""
    p = np.asarray(positions_m, np.float64)
    row = {"step": int(step)} | ({} if run_id is None else {"run_id": int(run_id)})
    row |= {"costs": np.asarray(costs, np.float64).tolist(), "lambda": np.asarray(lam, np.float64).tolist(),
            "positions_m": p.ravel().tolist(), "live": list(range(len(p))) if live is None else [int(i) for i in live]}
    return json.dumps(row)


@dataclass(frozen=True)
class RunRecords:
    """Rows of steps 0..last of one run (row k is step k)."""
    cfg: Config
    costs: np.ndarray          # (T, M) normalised J_m / J_ref
    lam: np.ndarray            # (T, M) field weights that hold from each step on
    positions_m: np.ndarray    # (T, N, 2)
    live: np.ndarray           # (T, N) bool
    title: str = ""

    @property
    def last_step(self) -> int:
        return len(self.costs) - 1

    @property
    def num_fields(self) -> int:
        return self.costs.shape[1]

    @property
    def num_robots(self) -> int:
        return self.positions_m.shape[1]

    @classmethod
    def from_steps(cls, cfg: Config, records, title: str = "") -> "RunRecords":
        """From an in-process episode's StepRecords (steps 0..k in order; every robot is live)."""
        records = list(records)
        if not records or [r.step for r in records] != list(range(len(records))):
            raise RenderError(f"records must be steps 0..k in order, got {[r.step for r in records][:10]}")
        pos = np.stack([np.asarray(r.positions_m, np.float64) for r in records])
        return cls(cfg, np.stack([np.asarray(r.costs, np.float64) for r in records]),
                   np.stack([np.asarray(r.lam, np.float64) for r in records]), pos,
                   np.ones(pos.shape[:2], bool), title)

    def upto(self, step: int) -> "RunRecords":
        """The records of steps 0..step."""
        k = step + 1
        return RunRecords(self.cfg, self.costs[:k], self.lam[:k], self.positions_m[:k], self.live[:k], self.title)


def read_config(run_dir: str | Path) -> Config:
    """The run folder's config.toml (the resolved config)."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise RenderError(f"run folder '{run_dir}' does not exist" if not run_dir.exists()
                          else f"'{run_dir}' is a file, not a run folder")
    path = run_dir / CONFIG_FILE
    if not path.is_file():
        raise RenderError(f"{path} does not exist (not a run folder?)")
    try:
        return config_from_dict(read_toml(path))
    except ConfigError as exc:
        raise RenderError(f"{path}: {exc}") from None


def _parse_row(line: str, where: str, step: int, m: int, n: int, run_id: int) -> tuple:
    try:
        row = json.loads(line)
    except ValueError as exc:
        raise RenderError(f"{where}: not a JSON row ({exc})") from None
    if not isinstance(row, dict):
        raise RenderError(f"{where}: a row must be a JSON object, got {type(row).__name__}")
    missing = [k for k in ("step", "costs", "lambda", "positions_m") if k not in row]
    if missing:
        raise RenderError(f"{where}: row lacks {', '.join(missing)}")
    if row["step"] != step:
        raise RenderError(f"{where}: step {row['step']!r} where step {step} was due (rows are steps 0, 1, ...)")
    if run_id and row.get("run_id", run_id) != run_id:
        raise RenderError(f"{where}: run id {row['run_id']} is not this run's ({run_id}, config.toml)")
    out = []
    for key, size in (("costs", m), ("lambda", m), ("positions_m", 2 * n)):
        try:
            v = np.asarray(row[key], np.float64)
        except (TypeError, ValueError):
            raise RenderError(f"{where}: {key} must be numbers") from None
        if v.shape != (size,) or not np.isfinite(v).all():
            raise RenderError(f"{where}: {key} must be {size} finite numbers, got {str(row[key])[:80]}")
        out.append(v)
    live = row.get("live", list(range(n)))
    if not isinstance(live, list) or not all(isinstance(i, int) and 0 <= i < n for i in live):
        raise RenderError(f"{where}: live must be robot indices in 0..{n - 1}, got {str(live)[:80]}")
    mask = np.zeros(n, bool)
    mask[live] = True
    return out[0], out[1], out[2].reshape(n, 2), mask


def load_run(run_dir: str | Path, title: str | None = None) -> RunRecords:
    """A finished (or interrupted) run folder's records; RenderError names what is missing or corrupt.

    A last line cut short (the writer was killed mid-row) is left out, as ``run_log.read_run`` does."""
    run_dir = Path(run_dir)
    cfg = read_config(run_dir)
    path = run_dir / EXACT_FILE
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise RenderError(f"{path} does not exist (not a finished run folder?)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise RenderError(f"{path}: cannot read it ({exc})") from None
    lines = text.split("\n")
    if lines[-1] == "":
        lines.pop()
    elif lines:                          # no newline after the last row: cut short unless it parses
        try:
            json.loads(lines[-1])
        except ValueError:
            lines.pop()
    if not lines:
        raise RenderError(f"{path} holds no row (the run never reached step 0?)")
    m, n = cfg.fields.num_fields, cfg.robots.num_robots
    rows = [_parse_row(line, f"{path}:{k + 1}", k, m, n, cfg.runtime.run_id) for k, line in enumerate(lines)]
    costs, lam, pos, live = (np.stack(c) for c in zip(*rows))
    return RunRecords(cfg, costs, lam, pos, live, run_title(run_dir, cfg) if title is None else title)


def run_title(run_dir: Path, cfg: Config) -> str:
    """'<controller>, <formulation> coverage, N=.., seed ..' from the run's summaries, where present."""
    controller = None
    for name, key in (("launch_summary.json", "controller"), ("episode.json", "controller")):
        try:
            controller = json.loads((run_dir / name).read_text()).get(key)
        except (OSError, ValueError, AttributeError):
            continue
        if controller:
            break
    stack = "ROS stack: " if (run_dir / "launch_summary.json").exists() else ""
    who = f"{controller}, " if controller else ""
    return f"{stack}{who}{cfg.dual.formulation} coverage, N={cfg.robots.num_robots}, seed {cfg.episode.seed}"


# ---- the scene: records + fields ---------------------------------------------------------------------

@dataclass
class Scene:
    run: RunRecords
    fields: np.ndarray                     # (M, H, W) densities, 1/m^2
    thresholds: np.ndarray | None = None   # constrained: alpha per constraint field
    _phi: tuple = field(default=(None, None), repr=False)

    def __post_init__(self):
        cfg, f = self.run.cfg, self.fields
        want = (self.run.num_fields, cfg.world.size_px, cfg.world.size_px)
        if f.shape != want:
            raise RenderError(f"fields have shape {f.shape}; the records need {want}")

    @classmethod
    def from_config(cls, run: RunRecords) -> "Scene":
        """The fields (and thresholds) of the records' config: the scenario of its seed."""
        from .scenario import EpisodeSetup
        setup = EpisodeSetup.make(run.cfg)
        return cls(run, setup.world.fields, setup.thresholds)

    @property
    def cfg(self) -> Config:
        return self.run.cfg

    @property
    def extent_m(self) -> tuple:
        s = self.cfg.world.size_m
        return (0.0, s, 0.0, s)

    def phi_lambda(self, step: int) -> np.ndarray:
        """sum_m lambda_m(step) phi_m (H, W); the last one is kept (lambda changes every T steps)."""
        lam = self.run.lam[step]
        key = lam.tobytes()
        if self._phi[0] != key:
            self._phi = (key, np.tensordot(lam, self.fields, axes=1))
        return self._phi[1]

    def phi_max(self, last_step: int | None = None) -> float:
        """The largest phi_lambda value over steps 0..last_step: one colour scale for an animation."""
        rows = self.run.lam[:None if last_step is None else last_step + 1]
        top = max(float(np.tensordot(lam, self.fields, axes=1).max()) for lam in np.unique(rows, axis=0))
        return top if top > 0 else 1.0


# ---- drawing ----------------------------------------------------------------------------------------

def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def field_colours(num_fields: int) -> list:
    plt = _plt()
    cmap = plt.get_cmap("tab10" if num_fields <= 10 else "tab20")
    return [cmap(m % cmap.N) for m in range(num_fields)]


@dataclass
class MapArtists:
    ax: object
    heat: object               # AxesImage of phi_lambda
    cells: object              # PolyCollection: one polygon per live robot
    cell_robots: np.ndarray    # robot index of each polygon
    edges: object              # LineCollection of the communication graph
    edge_pairs: np.ndarray     # (E, 2) robot pairs i < j of the segments
    robots: object             # Line2D of the live robots' positions
    dead: object               # Line2D of the dead robots' positions
    trails: list               # one Line2D per robot (empty without trails)
    focus: object | None       # marker of the robot shown in the robot view
    step: int = 0
    focus_robot: int | None = None


def draw_map(ax, scene: Scene, step: int, trails: bool = True, focus_robot: int | None = None,
             vmax: float | None = None) -> MapArtists:
    """phi_lambda, cells, communication graph, robots (and their trajectories) at ``step``."""
    from matplotlib.collections import LineCollection, PolyCollection
    cfg = scene.cfg
    heat = ax.imshow(scene.phi_lambda(step), origin="lower", extent=scene.extent_m, cmap="viridis",
                     vmin=0.0, vmax=vmax, interpolation="antialiased")
    cells = PolyCollection([], closed=True, facecolors="none", edgecolors="white", linewidths=0.8, alpha=0.9)
    ax.add_collection(cells)
    edges = LineCollection([], colors="#ff9f1c", linewidths=0.9, linestyles="--", alpha=0.9)
    ax.add_collection(edges)
    colours = [_plt().get_cmap("tab20")(i % 20) for i in range(scene.run.num_robots)]
    trail_lines = [ax.plot([], [], "-", color=colours[i], lw=1.0, alpha=0.85)[0]
                   for i in range(scene.run.num_robots)] if trails else []
    robots, = ax.plot([], [], "o", ms=5, mfc="#e63946", mec="white", mew=0.8, ls="none")
    dead, = ax.plot([], [], "x", ms=6, color="#bbbbbb", mew=1.5, ls="none")
    focus = None
    if focus_robot is not None:
        focus, = ax.plot([], [], "*", ms=13, mfc="none", mec="white", mew=1.2, ls="none")
    size = cfg.world.size_m
    ax.set_xlim(0, size)
    ax.set_ylim(0, size)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    art = MapArtists(ax, heat, cells, np.zeros(0, int), edges, np.zeros((0, 2), int), robots, dead, trail_lines,
                     focus, step, focus_robot)
    update_map(art, scene, step)
    return art


def update_map(art: MapArtists, scene: Scene, step: int) -> None:
    """Redraw a map's data for another step (the animation's frames)."""
    run, cfg = scene.run, scene.cfg
    pos, live = run.positions_m[step], run.live[step]
    idx = np.flatnonzero(live)
    art.heat.set_data(scene.phi_lambda(step))
    art.cells.set_verts(voronoi_polygons(pos[idx], cfg.world.size_m))
    art.cell_robots = idx
    adj = comm_adjacency(pos[idx], cfg.comm.comm_radius_m)
    a, b = np.nonzero(np.triu(adj))
    art.edge_pairs = np.stack([idx[a], idx[b]], axis=1)
    art.edges.set_segments([pos[[i, j]] for i, j in art.edge_pairs])
    art.robots.set_data(pos[idx, 0], pos[idx, 1])
    art.dead.set_data(pos[~live, 0], pos[~live, 1])
    for i, line in enumerate(art.trails):
        line.set_data(run.positions_m[:step + 1, i, 0], run.positions_m[:step + 1, i, 1])
    if art.focus is not None:
        art.focus.set_data(pos[[art.focus_robot], 0], pos[[art.focus_robot], 1])
    art.step = step
    lam = ", ".join(f"{v:.2f}" for v in run.lam[step][:8]) + (", ..." if run.num_fields > 8 else "")
    art.ax.set_title(f"step {step} (t = {step * cfg.dynamics.dt_s:g} s), max cost {run.costs[step].max():.3f}\n"
                     f"phi_lambda, lambda = [{lam}]", fontsize=9)


@dataclass
class FieldArtists:
    ax: object
    heat: object
    robots: object
    field_index: int


def draw_field(ax, scene: Scene, m: int, step: int) -> FieldArtists:
    """Field phi_m as a heat map with the live robots at ``step``."""
    run = scene.run
    pos, live = run.positions_m[step], run.live[step]
    heat = ax.imshow(scene.fields[m], origin="lower", extent=scene.extent_m, cmap="magma", vmin=0.0,
                     interpolation="antialiased")
    robots, = ax.plot(pos[live, 0], pos[live, 1], "o", ms=2.5, mfc="white", mec="none", ls="none")
    ax.set_title(f"phi_{m}: lambda {run.lam[step, m]:.2f}, cost {run.costs[step, m]:.3f}", fontsize=8,
                 color=field_colours(run.num_fields)[m])
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_xlim(0, scene.cfg.world.size_m)
    ax.set_ylim(0, scene.cfg.world.size_m)
    return FieldArtists(ax, heat, robots, m)


@dataclass
class RobotView:
    """What one robot held at one step."""
    robot: int
    step: int
    maps: ObservationMaps       # its own maps, replayed from its recorded positions
    weights: np.ndarray         # lambda / sum(lambda), as perception uses them
    pixel: np.ndarray           # (col, row) of its position
    crop: np.ndarray            # (L, L) weighted importance around it (local_map_px)
    boundary: np.ndarray        # (L, L) boundary map around it
    neighbours: np.ndarray      # indices of its live in-range neighbours
    cnn: np.ndarray | None      # (C, px, px) LPAC input when a perception function was given (0-3 drawn)


def replay_maps(scene: Scene, robot: int, step: int) -> ObservationMaps:
    """Robot ``robot``'s own maps after step ``step``: it senses at its pixel at every step it is live
    (world_sim sends observations to the live robots).  Sensing again from the same pixel reads the
    same window of the same static fields, which changes nothing, so it is skipped."""
    cfg, run = scene.cfg, scene.run
    maps = ObservationMaps(run.num_fields, cfg.world.size_px, cfg.sensing.local_map_px // 2)
    pixels = position_to_pixel(run.positions_m[:step + 1, robot], cfg.world.resolution_m_per_px, cfg.world.size_px)
    last = None
    for t in np.flatnonzero(run.live[:step + 1, robot]):
        if last is None or (pixels[t] != last).any():
            maps.integrate(sense(scene.fields, pixels[t], cfg.sensing.sensor_window_px))
            last = pixels[t]
    return maps


def robot_view(scene: Scene, robot: int, step: int, perception=None) -> RobotView:
    """``perception(maps, position_m, neighbour_positions_m, field_weights, cfg)`` -> (C, px, px), e.g.
    robot_node.perception.perception_input; None leaves the CNN input out."""
    cfg, run = scene.cfg, scene.run
    maps = replay_maps(scene, robot, step)
    lam = run.lam[step]
    weights = lam / lam.sum() if lam.sum() > 0 else lam
    pos, live = run.positions_m[step], run.live[step]
    pixel = position_to_pixel(pos[robot], cfg.world.resolution_m_per_px, cfg.world.size_px)
    crop, boundary = maps.crop(weights, pixel, cfg.sensing.local_map_px)
    adj = comm_adjacency(pos, cfg.comm.comm_radius_m)[robot] & live
    neighbours = np.flatnonzero(adj)
    cnn = None if perception is None else np.asarray(perception(maps, pos[robot], pos[neighbours], lam, cfg))
    return RobotView(robot, step, maps, weights, pixel, crop, boundary, neighbours, cnn)


@dataclass
class RobotViewArtists:
    view: RobotView
    observed: object            # AxesImage: the robot's own phi_lambda map (unseen pixels masked)
    crop_box: object            # Rectangle of the local crop on it
    crop: object                # AxesImage of the local crop
    cnn: list                   # AxesImages of the CNN input: importance, boundary, |neighbour offset|


def robot_view_panels(view: RobotView) -> int:
    return 2 if view.cnn is None else 5


def draw_robot_view(axes, scene: Scene, view: RobotView) -> RobotViewArtists:
    """``axes``: robot_view_panels(view) axes, left to right."""
    from matplotlib.patches import Rectangle
    cfg = scene.cfg
    res, half = cfg.world.resolution_m_per_px, cfg.sensing.local_map_px // 2
    seen = view.maps.weighted(view.weights)
    observed = np.ma.masked_array(seen, ~view.maps.seen)
    cmap = _plt().get_cmap("viridis").with_extremes(bad="#2b2b2b")
    ax = axes[0]
    im_obs = ax.imshow(observed, origin="lower", extent=scene.extent_m, cmap=cmap, vmin=0.0,
                       interpolation="antialiased")
    x0, y0 = (view.pixel[0] - half) * res, (view.pixel[1] - half) * res
    box = Rectangle((x0, y0), 2 * half * res, 2 * half * res, fill=False, ec="white", lw=1.0)
    ax.add_patch(box)
    p = scene.run.positions_m[view.step, view.robot]
    ax.plot([p[0]], [p[1]], "*", ms=9, mfc="none", mec="white", mew=1.0)
    ax.set_xlim(0, cfg.world.size_m)
    ax.set_ylim(0, cfg.world.size_m)
    ax.set_title(f"robot {view.robot}: own map of phi_lambda\n({view.maps.seen.mean():.0%} seen)", fontsize=8)
    local = (-half * res, half * res, -half * res, half * res)
    im_crop = axes[1].imshow(view.crop, origin="lower", extent=local, cmap="viridis", vmin=0.0,
                             interpolation="nearest")
    axes[1].set_title(f"local crop ({cfg.sensing.local_map_px} px)", fontsize=8)
    cnn = []
    if view.cnn is not None:
        offsets = np.hypot(view.cnn[2], view.cnn[3])
        rc = cfg.comm.comm_radius_m
        for a, img, extent, title in ((axes[2], view.cnn[0], local, "CNN in: importance"),
                                      (axes[3], view.cnn[1], local, "CNN in: boundary"),
                                      (axes[4], offsets, (-rc, rc, -rc, rc),
                                       f"CNN in: |neighbour offset| ({len(view.neighbours)})")):
            cnn.append(a.imshow(img, origin="lower", extent=extent, cmap="viridis", vmin=0.0,
                                interpolation="nearest"))
            a.set_title(f"{title}\n{img.shape[0]} px", fontsize=8)
    for a in axes:
        a.set_xticks([])
        a.set_yticks([])
    return RobotViewArtists(view, im_obs, box, im_crop, cnn)


@dataclass
class WorldArtists:
    fig: object
    maps: list                  # MapArtists, one per drawn step
    fields: list                # FieldArtists at the last drawn step
    view: RobotViewArtists | None


def world_figure(scene: Scene, steps: list[int], robot: int | None = 0, perception=None) -> WorldArtists:
    """One map per step (trajectories in every map after step 0), then the fields and robot ``robot``'s
    view at the last step (None: no robot view)."""
    plt = _plt()
    run = scene.run
    for s in steps:
        if not 0 <= s <= run.last_step:
            raise RenderError(f"step {s} is not in the records (0..{run.last_step})")
    if robot is not None and not 0 <= robot < run.num_robots:
        raise RenderError(f"robot {robot} is not in the run (0..{run.num_robots - 1})")
    last = steps[-1]
    view = robot_view(scene, robot, last, perception) if robot is not None else None
    cols_f = min(run.num_fields, 6)
    rows_f = math.ceil(run.num_fields / cols_f)
    heights = [5.4, 2.3 * rows_f] + ([2.5] if view is not None else [])
    fig = plt.figure(figsize=(12.0, sum(heights) + 0.6), layout="constrained")
    top, *rest = fig.subfigures(len(heights), 1, height_ratios=heights)
    if run.title:
        fig.suptitle(run.title, fontsize=11)
    vmax = scene.phi_max(last)
    map_axes = top.subplots(1, len(steps), squeeze=False)[0]
    maps = [draw_map(ax, scene, s, trails=s > 0, focus_robot=robot, vmax=vmax) for ax, s in zip(map_axes, steps)]
    field_axes = rest[0].subplots(rows_f, cols_f, squeeze=False).ravel()
    fields = [draw_field(field_axes[m], scene, m, last) for m in range(run.num_fields)]
    for ax in field_axes[run.num_fields:]:
        ax.set_visible(False)
    rest[0].suptitle(f"fields at step {last}", fontsize=9)
    view_art = None
    if view is not None:
        view_axes = rest[1].subplots(1, robot_view_panels(view), squeeze=False)[0]
        view_art = draw_robot_view(view_axes, scene, view)
        rest[1].suptitle(f"robot {robot} at step {last}: its own observations (replayed from its positions)",
                         fontsize=9)
    return WorldArtists(fig, maps, fields, view_art)


def save_world(path: str | Path, scene: Scene, steps: list[int], robot: int | None = 0, perception=None,
               dpi: int = 100) -> Path:
    """world.png (written to a temporary name and renamed: a reader never sees half a picture)."""
    path = Path(path)
    art = world_figure(scene, steps, robot, perception)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    try:
        art.fig.savefig(tmp, dpi=dpi)
    finally:
        _plt().close(art.fig)
    os.replace(tmp, path)
    return path


# ---- animation --------------------------------------------------------------------------------------

@dataclass
class CostArtists:
    ax: object
    lines: list                 # Line2D per field: normalised cost over steps 0..step
    max_line: object            # Line2D of the max over fields
    cursor: object              # vertical line at the step


def draw_costs(ax, scene: Scene, step: int, last_step: int | None = None) -> CostArtists:
    """Per-field normalised cost and their max up to ``step``, on axes spanning steps 0..last_step
    (constrained: the thresholds alpha dotted)."""
    run = scene.run
    last = run.last_step if last_step is None else last_step
    colours = field_colours(run.num_fields)
    lines = [ax.plot([], [], "-", color=colours[m], lw=1.3, label=f"field {m}")[0] for m in range(run.num_fields)]
    max_line, = ax.plot([], [], "k--", lw=1.0, label="max")
    if scene.thresholds is not None:
        first = run.num_fields - len(scene.thresholds)       # an objective field 0 has no threshold
        for k, alpha in enumerate(scene.thresholds):
            ax.axhline(alpha, color=colours[first + k], ls=":", lw=1.0)
    cursor = ax.axvline(step, color="#888888", lw=0.8)
    top = float(run.costs[:last + 1].max())
    ax.set_xlim(0, max(last, 1))
    ax.set_ylim(0, 1.05 * top if top > 0 else 1.0)
    ax.set_xlabel("step")
    ax.set_ylabel("normalised cost J_m / J_ref")
    ax.grid(True, alpha=0.3)
    ax.legend(ncol=2 if run.num_fields > 3 else 1, fontsize=7, loc="upper right")
    art = CostArtists(ax, lines, max_line, cursor)
    update_costs(art, scene, step)
    return art


def update_costs(art: CostArtists, scene: Scene, step: int) -> None:
    run = scene.run
    steps = np.arange(step + 1)
    for m, line in enumerate(art.lines):
        line.set_data(steps, run.costs[:step + 1, m])
    art.max_line.set_data(steps, run.costs[:step + 1].max(axis=1))
    art.cursor.set_xdata([step, step])


def frame_steps(last_step: int, every: int | None = None) -> list[int]:
    """Steps drawn as frames: 0, every, 2 every, ... and always the last (default: <= MAX_FRAMES + 1)."""
    every = max(1, math.ceil(last_step / MAX_FRAMES)) if every is None else every
    if every < 1:
        raise RenderError(f"frame step must be >= 1, got {every}")
    steps = list(range(0, last_step + 1, every))
    return steps if steps[-1] == last_step else steps + [last_step]


def ffmpeg_available() -> bool:
    from matplotlib import animation
    return animation.FFMpegWriter.isAvailable()


def choose_format(fmt: str = "auto") -> str:
    """'auto': mp4 when ffmpeg is on PATH (matplotlib's animation.ffmpeg_path), else gif (Pillow)."""
    if fmt not in FORMATS:
        raise RenderError(f"animation format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    if fmt == "auto":
        return "mp4" if ffmpeg_available() else "gif"
    if fmt == "mp4" and not ffmpeg_available():
        raise RenderError("mp4 needs ffmpeg on PATH (apt-get install ffmpeg); --format gif works without it")
    return fmt


def _gif_writer(fps: float):
    from matplotlib import animation

    class PaletteGifWriter(animation.PillowWriter):
        """matplotlib's PillowWriter keeps every frame until it writes the file: each is cut to a
        256-colour palette as it is grabbed (what a GIF frame holds anyway), 1 byte a pixel, not 3."""

        def grab_frame(self, **savefig_kwargs):
            super().grab_frame(**savefig_kwargs)
            frames = getattr(self, "_frames", None)      # matplotlib 3.11's list; left alone if it changes
            if frames and frames[-1].mode == "RGB":
                frames[-1] = frames[-1].quantize(256)
    return PaletteGifWriter(fps=fps)


@dataclass
class AnimationFigure:
    fig: object
    map: MapArtists
    costs: CostArtists


def animation_figure(scene: Scene, last_step: int) -> AnimationFigure:
    plt = _plt()
    fig = plt.figure(figsize=(11.0, 5.0), layout="constrained")
    ax_map, ax_cost = fig.subplots(1, 2, width_ratios=[1.0, 1.1])
    if scene.run.title:
        fig.suptitle(scene.run.title, fontsize=10)
    art = AnimationFigure(fig, draw_map(ax_map, scene, 0, vmax=scene.phi_max(last_step)),
                          draw_costs(ax_cost, scene, 0, last_step))
    fig.canvas.draw()                   # lay it out once: the frames keep that layout (no second draw each)
    fig.set_layout_engine("none")
    return art


def animate(out_dir: str | Path, scene: Scene, fmt: str = "auto", fps: float = 10.0, every: int | None = None,
            last_step: int | None = None, dpi: int = 90, progress=None) -> Path:
    """OUT/episode.mp4 or OUT/episode.gif of steps 0..last_step (default: the last recorded).
    ``progress(frames, description)`` wraps the frames' iterable, e.g. ``tqdm`` (the scripts pass it:
    world_sim does not depend on tqdm).  Written to a temporary name and renamed when complete."""
    from matplotlib import animation
    kind = choose_format(fmt)
    last = scene.run.last_step if last_step is None else last_step
    if not 0 <= last <= scene.run.last_step:
        raise RenderError(f"step {last} is not in the records (0..{scene.run.last_step})")
    if not (math.isfinite(fps) and fps > 0):
        raise RenderError(f"frame rate must be a positive number, got {fps}")
    steps = frame_steps(last, every)
    path = Path(out_dir) / f"episode.{kind}"
    tmp = path.with_name(f".episode.tmp.{kind}")
    writer = animation.FFMpegWriter(fps=fps, extra_args=["-pix_fmt", "yuv420p"]) if kind == "mp4" \
        else _gif_writer(fps)
    art = animation_figure(scene, last)
    try:
        with writer.saving(art.fig, str(tmp), dpi):
            for s in steps if progress is None else progress(steps, f"render {path.name}"):
                update_map(art.map, scene, s)
                update_costs(art.costs, scene, s)
                writer.grab_frame()
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    finally:
        _plt().close(art.fig)
    os.replace(tmp, path)
    return path
