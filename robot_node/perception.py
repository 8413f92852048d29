"""The LPAC perception input of one robot: a 4-channel image (paper, Sec. III-B, Perception).

- channel 0: the robot's own observed phi_lambda / sum(lambda), cropped local_map_px around it
  and area-averaged down to cnn_map_px (no aliasing), times the world area so that a uniform
  unit-mass field reads 1 (dividing by sum(lambda) keeps the scale of a single unit-mass field,
  and leaves the CVT geometry unchanged);
- channel 1: the boundary map, same crop, area-averaged (the fraction of seen out-of-world pixels);
- channels 2-3: each in-range neighbour's offset (dx, dy) / r_c, added at the pixel of that
  offset on a grid spanning +-r_c around the robot.
"""
from __future__ import annotations

import numpy as np
import torch

from world_sim.config import Config
from world_sim.sensing import ObservationMaps, position_to_pixel

NUM_CHANNELS = 4


def area_downsample(image: np.ndarray, out_px: int) -> np.ndarray:
    """Mean over square blocks: exact area averaging when the size divides evenly."""
    h, w = image.shape[-2:]
    if h % out_px or w % out_px:
        raise ValueError(f"image of {h}x{w} px does not split into {out_px}x{out_px} blocks")
    b = h // out_px
    return image.reshape(*image.shape[:-2], out_px, b, out_px, b).mean(axis=(-3, -1))


def neighbour_channels(offsets_m: np.ndarray, comm_radius_m: float, out_px: int) -> np.ndarray:
    """Channels 2-3: neighbour offsets scaled by r_c, deposited where they point on the grid."""
    img = np.zeros((2, out_px, out_px), np.float32)
    d = np.reshape(np.asarray(offsets_m, np.float64), (-1, 2)) / comm_radius_m   # in [-1, 1]
    if len(d):
        idx = np.clip(np.floor((d + 1.0) * (out_px / 2.0)).astype(np.int64), 0, out_px - 1)
        np.add.at(img[0], (idx[:, 1], idx[:, 0]), d[:, 0])
        np.add.at(img[1], (idx[:, 1], idx[:, 0]), d[:, 1])
    return img


def perception_input(maps: ObservationMaps, position_m: np.ndarray, neighbour_positions_m: np.ndarray,
                     field_weights: np.ndarray, cfg: Config) -> np.ndarray:
    """(4, cnn_map_px, cnn_map_px) float32 input of one robot, from its own information only."""
    w = np.asarray(field_weights, np.float64)
    total = w.sum()
    w = w / total if total > 0 else w
    pixel = position_to_pixel(position_m, cfg.world.resolution_m_per_px, cfg.world.size_px)
    imp, bnd = maps.crop(w, pixel, cfg.sensing.local_map_px)
    out = np.empty((NUM_CHANNELS, cfg.sensing.cnn_map_px, cfg.sensing.cnn_map_px), np.float32)
    out[0] = area_downsample(imp, cfg.sensing.cnn_map_px) * (cfg.world.size_m ** 2)
    out[1] = area_downsample(bnd, cfg.sensing.cnn_map_px)
    offsets = np.reshape(neighbour_positions_m, (-1, 2)) - np.reshape(position_m, (1, 2))
    out[2:] = neighbour_channels(offsets, cfg.comm.comm_radius_m, cfg.sensing.cnn_map_px)
    return out


def swarm_inputs(robot_maps: list[ObservationMaps], positions_m: np.ndarray, adjacency: np.ndarray,
                 field_weights: np.ndarray, cfg: Config) -> np.ndarray:
    """(N, 4, px, px): every robot's input, each built from that robot's information alone."""
    return np.stack([perception_input(robot_maps[i], positions_m[i], positions_m[adjacency[i]], field_weights, cfg)
                     for i in range(len(positions_m))])


def dihedral(x: torch.Tensor, y: torch.Tensor, k: int):
    """Apply symmetry k of the square's group to images (..., C, H, W) and actions (..., 2).

    Image axes are (row = y, col = x); channels 2-3 and the actions are (x, y) vectors and turn
    with the image.
    """
    vec = torch.stack([x[..., 2, :, :], x[..., 3, :, :]], dim=-1)       # (..., H, W, 2)
    maps, a = x[..., :2, :, :], y
    if k & 1:   # mirror x
        maps, vec, a = maps.flip(-1), vec.flip(-2) * vec.new_tensor([-1.0, 1.0]), a * a.new_tensor([-1.0, 1.0])
    if k & 2:   # mirror y
        maps, vec, a = maps.flip(-2), vec.flip(-3) * vec.new_tensor([1.0, -1.0]), a * a.new_tensor([1.0, -1.0])
    if k & 4:   # swap x and y
        maps, vec, a = maps.transpose(-1, -2), vec.transpose(-2, -3).flip(-1), a.flip(-1)
    return torch.cat([maps, vec.movedim(-1, -3)], dim=-3), a
