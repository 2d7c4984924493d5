r"""2D Euclidean signed distance fields (ESDF) of obstacle footprints.

Grid convention (shared by :class:`Esdf`, :func:`crop_esdf` and
:func:`sample_esdf`): ``values[i, j]`` is the signed distance at the cell
centre

.. math::

    p_W = \text{origin}_W + \text{resolution}\,(j, i),

so columns run along world x and rows along world y; ``origin_W`` is the
world xy of cell (0, 0)'s centre. Distances are in meters, positive in free
space and negative inside obstacles.

The field is computed from a rasterised occupancy grid (a cell is occupied
when an obstacle blocks its centre, :meth:`World.blocks`: the centre lies in
a prism's footprint, or the vertical segment through it across the world's
height band meets a mesh) with an exact Euclidean distance
transform between cell centres, shifted by half a cell so that the zero
level lies between occupied and free centres. Against the true distance to
the footprint the error is below one cell (tested).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from scipy import ndimage

from ikap_drake._compiled_kinematics import compiled
from ikap_drake.worlds._world import World

__all__ = ["DEFAULT_ESDF_RESOLUTION", "Esdf", "compute_esdf", "crop_esdf", "sample_esdf"]

DEFAULT_ESDF_RESOLUTION = 0.05


@compiled
def _bilinear(values: np.ndarray, origin_W: np.ndarray, resolution: float,
              p_W: np.ndarray) -> np.ndarray:
    """:meth:`Esdf.distance` (K,) at finite points p_W (K, 2), in one compiled
    loop."""
    h, w = values.shape
    distances = np.empty(p_W.shape[0])
    for k in range(p_W.shape[0]):
        u = min(max((p_W[k, 0] - origin_W[0]) / resolution, 0.0), w - 1)
        v = min(max((p_W[k, 1] - origin_W[1]) / resolution, 0.0), h - 1)
        j, i = min(int(math.floor(u)), w - 2), min(int(math.floor(v)), h - 2)
        a, b = u - j, v - i
        distances[k] = ((1 - a) * (1 - b) * values[i, j] + a * (1 - b) * values[i, j + 1]
                        + (1 - a) * b * values[i + 1, j] + a * b * values[i + 1, j + 1])
    return distances


@dataclass(frozen=True, eq=False)
class Esdf:
    """A 2D signed distance grid.

    Args:
        origin_W: (2,) world xy of cell (0, 0)'s centre, meters.
        resolution: cell size, meters.
        values: (h, w) float32 signed distances, meters (see module doc).
    """

    origin_W: np.ndarray
    resolution: float
    values: np.ndarray

    def __post_init__(self):
        values = np.asarray(self.values, dtype=np.float32)
        if values.ndim != 2 or min(values.shape) < 2:
            raise ValueError(f"Esdf values must be (h, w) with h, w >= 2, got {values.shape}")
        if not (math.isfinite(self.resolution) and self.resolution > 0):
            raise ValueError(f"Esdf resolution must be positive, got {self.resolution!r}")
        object.__setattr__(self, "values", values)
        object.__setattr__(self, "origin_W", np.asarray(self.origin_W, dtype=np.float64))
        object.__setattr__(self, "resolution", float(self.resolution))

    @property
    def shape(self) -> tuple[int, int]:
        return self.values.shape

    def cell_centers(self) -> np.ndarray:
        """World xy of every cell centre, (h, w, 2)."""
        h, w = self.shape
        jj, ii = np.meshgrid(np.arange(w), np.arange(h))
        return self.origin_W + self.resolution * np.stack((jj, ii), axis=-1)

    def distance(self, p_W: np.ndarray) -> np.ndarray:
        """Bilinear interpolation at finite points (..., 2), meters (float64
        (...)); points outside the grid take the value at the nearest border
        (as ``sample_esdf``)."""
        p_W = np.asarray(p_W, dtype=np.float64)
        if p_W.ndim == 0 or p_W.shape[-1] != 2:
            raise ValueError(f"Esdf.distance: points must have shape (..., 2), meters, got "
                             f"{p_W.shape}")
        if not np.isfinite(p_W).all():
            raise ValueError("Esdf.distance: points must be finite, got NaN or inf")
        return _bilinear(self.values, self.origin_W, self.resolution,
                         p_W.reshape(-1, 2)).reshape(p_W.shape[:-1])


def compute_esdf(world: World, *, resolution: float = DEFAULT_ESDF_RESOLUTION,
                 margin: float = 1.0) -> Esdf:
    """The signed distance field of ``world``'s obstacle footprints (within
    its height band).

    Args:
        world: the world.
        resolution: cell size, meters (default 5 cm).
        margin: the grid covers :meth:`World.extent` grown by this, meters.

    Returns:
        the :class:`Esdf`. A world without obstacles gets the grid diagonal
        everywhere (a finite "far").
    """
    if not (math.isfinite(resolution) and resolution > 0):
        raise ValueError(f"ESDF resolution must be positive, got {resolution!r}")
    x_min, y_min, x_max, y_max = world.extent()
    origin = np.array([x_min - margin, y_min - margin])
    w = int(math.ceil((x_max + margin - origin[0]) / resolution)) + 1
    h = int(math.ceil((y_max + margin - origin[1]) / resolution)) + 1
    occupied = np.zeros((h, w), dtype=bool)
    for obstacle in world.obstacles:
        a0, b0, a1, b1 = obstacle.aabb()
        j0 = max(int(math.floor((a0 - origin[0]) / resolution)), 0)
        i0 = max(int(math.floor((b0 - origin[1]) / resolution)), 0)
        j1 = min(int(math.ceil((a1 - origin[0]) / resolution)) + 1, w)
        i1 = min(int(math.ceil((b1 - origin[1]) / resolution)) + 1, h)
        jj, ii = np.meshgrid(np.arange(j0, j1), np.arange(i0, i1))
        p = origin + resolution * np.stack((jj.ravel(), ii.ravel()), axis=-1)
        occupied[i0:i1, j0:j1] |= world.blocks(obstacle, p).reshape(jj.shape)
    if not occupied.any():
        return Esdf(origin, resolution, np.full((h, w), math.hypot(h, w) * resolution))
    outside = ndimage.distance_transform_edt(~occupied)
    inside = ndimage.distance_transform_edt(occupied)
    values = np.where(occupied, 0.5 - inside, outside - 0.5) * resolution
    return Esdf(origin, resolution, values.astype(np.float32))


def crop_esdf(esdf: Esdf, center_W, *, extent: float, resolution: float) -> Esdf:
    """A square, axis-aligned window of ``esdf`` around ``center_W``.

    The window has ``n = round(extent / resolution)`` cells a side; its cells
    sit on the lattice ``esdf.origin_W + k * resolution`` nearest to being
    centred on ``center_W``, so where ``resolution`` is a multiple of the
    source resolution the crop copies source values exactly. Outside the
    source grid the border value is repeated (as ``sample_esdf`` does).

    Args:
        esdf: the source field.
        center_W: (2,) world xy, meters.
        extent: side of the window, meters.
        resolution: cell size of the window, meters.
    """
    n = int(round(extent / resolution))
    if n < 2:
        raise ValueError(f"ESDF crop needs at least 2 cells a side; extent {extent} m at "
                         f"{resolution} m gives {n}")
    corner = np.asarray(center_W, dtype=np.float64) - resolution * (n - 1) / 2
    k = np.round((corner - esdf.origin_W) / resolution)
    origin = esdf.origin_W + k * resolution
    steps = np.arange(n) * resolution
    rows = (origin[1] - esdf.origin_W[1] + steps) / esdf.resolution
    cols = (origin[0] - esdf.origin_W[0] + steps) / esdf.resolution
    h, w = esdf.shape
    rows_int, cols_int = np.round(rows), np.round(cols)
    if np.allclose(rows, rows_int, atol=1e-6) and np.allclose(cols, cols_int, atol=1e-6):
        ii = np.clip(rows_int.astype(np.int64), 0, h - 1)
        jj = np.clip(cols_int.astype(np.int64), 0, w - 1)
        values = esdf.values[np.ix_(ii, jj)]
    else:
        grid_i, grid_j = np.meshgrid(np.clip(rows, 0, h - 1), np.clip(cols, 0, w - 1),
                                     indexing="ij")
        values = ndimage.map_coordinates(esdf.values, (grid_i, grid_j), order=1, mode="nearest")
    return Esdf(origin, resolution, values)


def sample_esdf(esdf: torch.Tensor, origin_W: torch.Tensor,
                resolution: float | torch.Tensor, p_W: torch.Tensor) -> torch.Tensor:
    r"""Differentiable bilinear lookup of batched ESDF grids at world points.

    Uses ``F.grid_sample`` (bilinear, ``align_corners=True``, border padding):
    the normalised coordinate of a point is

    .. math::

        g_x = 2\,\frac{p_x - o_x}{r\,(w - 1)} - 1,\qquad
        g_y = 2\,\frac{p_y - o_y}{r\,(h - 1)} - 1,

    so that -1 and +1 are the centres of the first and last cells. Gradients
    flow to ``p_W`` (and to ``esdf``); outside the grid the border value
    holds and the gradient with respect to the points is zero.

    Args:
        esdf: (B, 1, h, w) grids, meters, ``esdf[b, 0, i, j]`` at
            ``origin_W[b] + resolution * (j, i)``.
        origin_W: (B, 2) world xy of cell (0, 0)'s centre, meters.
        resolution: cell size, meters: a float or a (B,) tensor.
        p_W: (B, N, 2) query points in W, meters.

    Returns:
        (B, N) distances, meters.
    """
    if esdf.ndim != 4 or esdf.shape[1] != 1:
        raise ValueError(f"sample_esdf: esdf must be (B, 1, h, w), got {tuple(esdf.shape)}")
    B, _, h, w = esdf.shape
    if origin_W.shape != (B, 2):
        raise ValueError(f"sample_esdf: origin_W must be ({B}, 2), got {tuple(origin_W.shape)}")
    if p_W.ndim != 3 or p_W.shape[0] != B or p_W.shape[2] != 2:
        raise ValueError(f"sample_esdf: p_W must be ({B}, N, 2), got {tuple(p_W.shape)}")
    resolution = torch.as_tensor(resolution, dtype=p_W.dtype, device=p_W.device)
    if resolution.ndim == 0:
        resolution = resolution.expand(B)
    if resolution.shape != (B,):
        raise ValueError(f"sample_esdf: resolution must be a float or ({B},), "
                         f"got {tuple(resolution.shape)}")
    size = torch.tensor([w - 1, h - 1], dtype=p_W.dtype, device=p_W.device)
    cells = (p_W - origin_W.to(p_W.dtype).unsqueeze(1)) / resolution.view(B, 1, 1)
    grid = (2 * cells / size - 1).unsqueeze(2)
    out = F.grid_sample(esdf.to(p_W.dtype), grid, mode="bilinear", padding_mode="border",
                        align_corners=True)
    return out[:, 0, :, 0]
