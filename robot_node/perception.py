"""The LPAC perception input of one robot: a 4-channel image (paper, Sec. III-B, Perception),
with two more channels when ``sensing.fine_map_px`` > 0 (multi-scale perception, beyond the paper).

- channel 0: the robot's own observed phi_lambda / sum(lambda), cropped local_map_px around it
  and area-averaged down to cnn_map_px (no aliasing), times the world area so that a uniform
  unit-mass field reads 1 (dividing by sum(lambda) keeps the scale of a single unit-mass field,
  and leaves the CVT geometry unchanged);
- channel 1: the boundary map, same crop, area-averaged (the fraction of seen out-of-world pixels);
- channels 2-3: each in-range neighbour's offset (dx, dy) / r_c, added at the pixel of that
  offset on a grid spanning +-r_c around the robot;
- channels 4-5 (fine_map_px > 0): channels 0 and 1 again on the centred fine_map_px crop, so a
  CNN pixel spans fine_map_px / cnn_map_px map pixels there instead of local_map_px / cnn_map_px
  (late in an episode the goal often lies within one coarse pixel of the robot).  They come last
  so that a 4-channel network widens with zero weights on them (robot_node/lpac.widen_to).
"""
from __future__ import annotations

import weakref

import numpy as np
import torch

from world_sim.config import Config
from world_sim.sensing import ObservationMaps, position_to_pixel

PAPER_CHANNELS = 4          # importance, boundary, neighbour dx, dy
FINE_CHANNELS = 2           # importance and boundary of the fine crop (sensing.fine_map_px > 0)
PAIRWISE_LANES = 8          # numpy's pairwise summation: 8 running sums, then a fixed tree
PAIRWISE_MAX_PX = 128       # numpy splits longer runs recursively (not reproduced: no such blocks here)


def num_channels(cfg: Config) -> int:
    """Channels of the CNN input under ``cfg``: the paper's 4, plus 2 with a fine crop."""
    return PAPER_CHANNELS + (FINE_CHANNELS if cfg.sensing.fine_map_px else 0)


def map_channel_index(cfg: Config) -> list[int]:
    """Input channels that are map images (scalars per pixel; the others are the neighbour vectors),
    in the order ``map_channels`` returns them."""
    return [0, 1] + list(range(PAPER_CHANNELS, num_channels(cfg)))


def cnn_pixel_m(cfg: Config) -> float:
    """The side of one CNN input pixel of the local map, in metres (8 m with the paper's defaults)."""
    return cfg.sensing.local_map_px / cfg.sensing.cnn_map_px * cfg.world.resolution_m_per_px


def goal_within_pixel(goal_offset_m: np.ndarray, pixel_m: float) -> np.ndarray:
    """(..., N): the robot's goal lies closer than ``pixel_m`` (one CNN pixel): the split that issue 19's
    diagnosis (imitation_fit.py, takeover.py) and train.py's --far-weight share."""
    return np.linalg.norm(goal_offset_m, axis=-1) < pixel_m


def area_downsample(image: np.ndarray, out_px: int) -> np.ndarray:
    """Mean over square blocks: exact area averaging when the size divides evenly.

    float32 images get the bits of ``image.reshape(..., out_px, b, out_px, b).mean(axis=(-3, -1))``
    (the reference; tests/test_lpac.py compares them) from a few whole-array additions in numpy's
    own order, 3.5x faster on 256 -> 32 px crops: numpy's inner reduction loop sums one block row
    of b contiguous pixels (``block_row_sums``), and adds the b row sums in turn to a zero.  A
    single block (out_px 1) numpy sums as one run of b * b pixels: that case, and wide blocks,
    take numpy's mean.
    """
    h, w = image.shape[-2:]
    if h % out_px or w % out_px:
        raise ValueError(f"image of {h}x{w} px does not split into {out_px}x{out_px} blocks")
    b = h // out_px
    blocks = image.reshape(*image.shape[:-2], out_px, b, out_px, b)
    if image.dtype != np.float32 or out_px == 1 or b > PAIRWISE_MAX_PX:
        return blocks.mean(axis=(-3, -1))
    rows = block_row_sums(blocks)                       # (..., out_px, b, out_px)
    total = np.zeros(rows[..., 0, :].shape, np.float32)
    for r in range(b):
        total += rows[..., r, :]
    total /= b * b
    return total


def block_row_sums(values: np.ndarray) -> np.ndarray:
    """Sums over the last axis (n <= 128) in the order of numpy's float32 pairwise summation:
    below 8 terms one by one from zero; else 8 lanes of strided running sums, combined as
    ((l0 + l1) + (l2 + l3)) + ((l4 + l5) + (l6 + l7)), then the n % 8 remaining terms one by one."""
    n = values.shape[-1]
    if n < PAIRWISE_LANES:
        total = np.zeros(values.shape[:-1], values.dtype)
        for i in range(n):
            total += values[..., i]
        return total
    lanes = values[..., :PAIRWISE_LANES]
    tail = n - n % PAIRWISE_LANES
    if tail > PAIRWISE_LANES:
        lanes = lanes.copy()            # running sums (for 8 <= n < 16 the lanes are the values)
        for i in range(PAIRWISE_LANES, tail, PAIRWISE_LANES):
            lanes += values[..., i:i + PAIRWISE_LANES]
    pairs = lanes[..., 0::2] + lanes[..., 1::2]
    quads = pairs[..., 0::2] + pairs[..., 1::2]
    total = quads[..., 0] + quads[..., 1]
    for i in range(tail, n):
        total += values[..., i]
    return total


def neighbour_channels(offsets_m: np.ndarray, comm_radius_m: float, out_px: int) -> np.ndarray:
    """Channels 2-3: neighbour offsets scaled by r_c, deposited where they point on the grid."""
    offsets = np.reshape(offsets_m, (-1, 2))
    return swarm_neighbour_channels(offsets, np.zeros(len(offsets), np.int64), 1, comm_radius_m, out_px)[0]


def neighbour_pixels(offsets_m: np.ndarray, comm_radius_m: float, out_px: int):
    """Offsets scaled by r_c (K, 2), in [-1, 1], and the (col, row) pixel of the +-r_c grid each
    one lands on (K, 2)."""
    d = np.reshape(np.asarray(offsets_m, np.float64), (-1, 2)) / comm_radius_m
    return d, np.clip(np.floor((d + 1.0) * (out_px / 2.0)).astype(np.int64), 0, out_px - 1)


def swarm_neighbour_channels(offsets_m: np.ndarray, owners: np.ndarray, num_robots: int, comm_radius_m: float,
                             out_px: int) -> np.ndarray:
    """Channels 2-3 of every robot (N, 2, px, px): offset k is robot owners[k]'s neighbour.  One
    ``np.add.at`` adds, pixel by pixel, in the order of the offsets: per robot in the order of
    its own list, as ``neighbour_channels`` does."""
    img = np.zeros((num_robots, 2, out_px, out_px), np.float32)
    d, idx = neighbour_pixels(offsets_m, comm_radius_m, out_px)
    if len(d):
        np.add.at(img[:, 0], (owners, idx[:, 1], idx[:, 0]), d[:, 0])
        np.add.at(img[:, 1], (owners, idx[:, 1], idx[:, 0]), d[:, 1])
    return img


def normalised_weights(field_weights: np.ndarray) -> np.ndarray:
    """lambda / sum(lambda) (float64), or lambda itself when it sums to zero."""
    w = np.asarray(field_weights, np.float64)
    total = w.sum()
    return w / total if total > 0 else w


def perception_input(maps: ObservationMaps, position_m: np.ndarray, neighbour_positions_m: np.ndarray,
                     field_weights: np.ndarray, cfg: Config) -> np.ndarray:
    """(num_channels(cfg), cnn_map_px, cnn_map_px) float32 input of one robot, from its own information only."""
    pixel = position_to_pixel(position_m, cfg.world.resolution_m_per_px, cfg.world.size_px)
    out = np.empty((num_channels(cfg), cfg.sensing.cnn_map_px, cfg.sensing.cnn_map_px), np.float32)
    out[map_channel_index(cfg)] = map_channels(maps, normalised_weights(field_weights), pixel, cfg)
    offsets = np.reshape(neighbour_positions_m, (-1, 2)) - np.reshape(position_m, (1, 2))
    out[2:4] = neighbour_channels(offsets, cfg.comm.comm_radius_m, cfg.sensing.cnn_map_px)
    return out


def map_channels(maps: ObservationMaps, weights: np.ndarray, pixel: np.ndarray, cfg: Config) -> np.ndarray:
    """The map channels (2, or 4 with a fine crop; cnn_map_px square, float32) of normalised weights:
    importance and boundary of the local_map_px crop of ``ObservationMaps.crop``, then of the centred
    fine_map_px crop, read in place (no copies) and area-averaged."""
    size, fine, px = cfg.sensing.local_map_px, cfg.sensing.fine_map_px, cfg.sensing.cnn_map_px
    oc, orow = int(pixel[0]) - size // 2, int(pixel[1]) - size // 2
    importance = maps.weighted_window(weights, oc, orow, size, size, copy=False)
    boundary = maps.boundary_window(oc, orow, size)
    out = np.empty((num_channels(cfg) - 2, px, px), np.float32)          # all but the neighbour vectors
    out[0], out[1] = crop_channels(importance, boundary, px, cfg.world.size_m)
    if fine:
        # Both sides are even: the fine crop (origin pixel - fine/2) is the centre of the local one.
        inner = slice(size // 2 - fine // 2, size // 2 + fine // 2)
        out[2], out[3] = crop_channels(importance[inner, inner], boundary[inner, inner], px, cfg.world.size_m)
    return out


def crop_channels(importance: np.ndarray, boundary: np.ndarray, out_px: int, world_size_m: float):
    """One crop's importance (times the world area: a uniform unit-mass field reads 1) and boundary
    fraction, area-averaged to out_px."""
    imp = area_downsample(importance, out_px) * (world_size_m ** 2)
    if boundary.any():          # 0/1 pixels: every summation order gives count / b^2 exactly
        return imp, area_downsample(boundary.astype(np.float32), out_px)
    return imp, 0.0             # most robots see no boundary


class MapChannelCache:
    """Each robot's map channels (``map_channels``) of its last step, reused while what they are made
    of is unchanged: the same maps object with no observation integrated since, the same pixel, the
    same weights.
    A robot moves under a pixel per step, and the in-process episode does not re-sense a robot
    still on its pixel: about half the robots reuse theirs."""

    def __init__(self):
        self._entries: dict[int, tuple] = {}        # robot -> (weakref to its maps, key, channels)

    def channels(self, robot: int, maps: ObservationMaps, weights: np.ndarray, pixel: np.ndarray,
                 cfg: Config) -> np.ndarray:
        key = (int(pixel[0]), int(pixel[1]), maps.integrations, weights.tobytes(), cfg.sensing, cfg.world.size_m)
        entry = self._entries.get(robot)
        if entry is not None and entry[0]() is maps and entry[1] == key:
            return entry[2]
        channels = map_channels(maps, weights, pixel, cfg)
        self._entries[robot] = (weakref.ref(maps), key, channels)   # weak: an old episode's maps may go
        return channels


def swarm_inputs(robot_maps: list[ObservationMaps], positions_m: np.ndarray, adjacency: np.ndarray,
                 field_weights: np.ndarray, cfg: Config, cache: MapChannelCache | None = None) -> np.ndarray:
    """(N, num_channels(cfg), px, px): every robot's input, each built from that robot's information
    alone: robot i's is ``perception_input`` with its neighbours in index order, bit for bit (tests check)."""
    p = np.asarray(positions_m)
    n, px = len(p), cfg.sensing.cnn_map_px
    w = normalised_weights(field_weights)
    pixels = position_to_pixel(p, cfg.world.resolution_m_per_px, cfg.world.size_px)
    out = np.empty((n, num_channels(cfg), px, px), np.float32)
    index = map_channel_index(cfg)
    for i in range(n):
        out[i, index] = cache.channels(i, robot_maps[i], w, pixels[i], cfg) if cache is not None \
            else map_channels(robot_maps[i], w, pixels[i], cfg)
    owners, neighbours = np.nonzero(np.asarray(adjacency, bool))           # row-major: i, then j ascending
    out[:, 2:4] = swarm_neighbour_channels(p[neighbours] - p[owners], owners, n, cfg.comm.comm_radius_m, px)
    return out


def dihedral(x: torch.Tensor, y: torch.Tensor, k: int):
    """Apply symmetry k of the square's group to images (..., C, H, W) and actions (..., 2).

    Image axes are (row = y, col = x); channels 2-3 and the actions are (x, y) vectors and turn
    with the image; every other channel (0-1, and the fine crop's 4-5) is a map and only moves.
    """
    vec = torch.stack([x[..., 2, :, :], x[..., 3, :, :]], dim=-1)       # (..., H, W, 2)
    maps, a = torch.cat([x[..., :2, :, :], x[..., PAPER_CHANNELS:, :, :]], dim=-3), y
    if k & 1:   # mirror x
        maps, vec, a = maps.flip(-1), vec.flip(-2) * vec.new_tensor([-1.0, 1.0]), a * a.new_tensor([-1.0, 1.0])
    if k & 2:   # mirror y
        maps, vec, a = maps.flip(-2), vec.flip(-3) * vec.new_tensor([1.0, -1.0]), a * a.new_tensor([1.0, -1.0])
    if k & 4:   # swap x and y
        maps, vec, a = maps.transpose(-1, -2), vec.transpose(-2, -3).flip(-1), a.flip(-1)
    return torch.cat([maps[..., :2, :, :], vec.movedim(-1, -3), maps[..., 2:, :, :]], dim=-3), a
