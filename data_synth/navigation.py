"""Bird's-eye occupancy with body-radius clearance, and A* paths between free points.

The grid covers the room at ``resolution`` metres per cell. A cell is blocked
when its centre is closer than ``clearance`` to a furniture footprint or to a
wall, so a path through free cells keeps a body of that radius off everything.
"""
from __future__ import annotations

import heapq
import math

import numpy as np

from .scene import Scene


class PathError(ValueError):
    """A path query that cannot be answered (point blocked, outside the room, no route)."""


class OccupancyGrid:
    def __init__(self, scene: Scene, resolution: float = 0.05, clearance: float = 0.35):
        if not resolution > 0:
            raise ValueError(f"grid resolution must be positive, got {resolution}")
        if not clearance >= 0:
            raise ValueError(f"clearance must be >= 0, got {clearance}")
        self.scene, self.res, self.clearance = scene, float(resolution), float(clearance)
        self.nx = max(1, int(math.ceil(scene.size[0] / resolution)))
        self.ny = max(1, int(math.ceil(scene.size[1] / resolution)))
        xs = (np.arange(self.nx) + 0.5) * resolution
        ys = (np.arange(self.ny) + 0.5) * resolution
        X, Y = np.meshgrid(xs, ys, indexing="ij")           # (nx, ny)
        self.dist = self._distance_to_obstacles(X, Y)       # metres, 2D
        self.blocked = self.dist < clearance                # (nx, ny) bool

    def _distance_to_obstacles(self, X, Y):
        sx, sy = self.scene.size
        d = np.minimum.reduce([X, sx - X, Y, sy - Y])       # to the walls
        for o in self.scene.objects:
            c, h, yaw = o.boxes()
            for ci, hi in zip(c, h):
                dx, dy = X - ci[0], Y - ci[1]
                cs, sn = math.cos(yaw[0]), math.sin(yaw[0])
                qx = np.abs(cs * dx + sn * dy) - hi[0]
                qy = np.abs(-sn * dx + cs * dy) - hi[1]
                box_d = np.hypot(np.maximum(qx, 0), np.maximum(qy, 0)) + np.minimum(np.maximum(qx, qy), 0)
                d = np.minimum(d, box_d)
        return d

    # --- cells <-> metres -------------------------------------------------------
    def cell(self, xy) -> tuple:
        x, y = float(xy[0]), float(xy[1])
        return min(self.nx - 1, max(0, int(x / self.res))), min(self.ny - 1, max(0, int(y / self.res)))

    def center(self, ij) -> np.ndarray:
        return (np.asarray(ij, float) + 0.5) * self.res

    def is_free(self, xy) -> bool:
        if not bool(self.scene.contains_xy(xy)):
            return False
        return not self.blocked[self.cell(xy)]

    def explain(self, xy) -> str:
        """Why a point is not free (for error messages)."""
        x, y = float(xy[0]), float(xy[1])
        if not bool(self.scene.contains_xy((x, y))):
            return f"({x:.2f}, {y:.2f}) is outside the room [0, {self.scene.size[0]:.2f}] x [0, {self.scene.size[1]:.2f}]"
        import torch
        for o in self.scene.objects:
            if float(self.scene.sdf(torch.tensor([[x, y, 0.05]]), [o.id])) < self.clearance:
                return f"({x:.2f}, {y:.2f}) is inside or within {self.clearance} m of {o.label} #{o.id}"
        return f"({x:.2f}, {y:.2f}) is within {self.clearance} m of a wall"

    def random_free_point(self, rng: np.random.Generator, margin: float = 0.0, reachable_from=None) -> np.ndarray:
        """A random point of a free cell; with ``reachable_from`` (xy), only of cells a route from there
        reaches (furniture can cut a cluttered room into parts)."""
        ok = self.dist >= self.clearance + margin
        if reachable_from is not None:
            from scipy.sparse.csgraph import dijkstra

            s = self.cell(np.asarray(reachable_from, float))
            if not self.is_free(np.asarray(reachable_from, float)):
                raise PathError(f"reachable_from {self.explain(np.asarray(reachable_from, float))}")
            ok &= np.isfinite(dijkstra(self._graph(), indices=s[0] * self.ny + s[1])).reshape(ok.shape)
        free = np.argwhere(ok)
        if len(free) == 0:
            raise PathError(f"scene {self.scene.id} has no free cell with clearance {self.clearance + margin} m"
                            + ("" if reachable_from is None else f" reachable from {tuple(np.round(reachable_from, 2))}"))
        ij = free[rng.integers(len(free))]
        return self.center(ij) + rng.uniform(-0.5, 0.5, 2) * self.res * 0.5

    # --- A* -----------------------------------------------------------------------
    _NEIGH = [(-1, 0, 1.0), (1, 0, 1.0), (0, -1, 1.0), (0, 1, 1.0),
              (-1, -1, math.sqrt(2)), (-1, 1, math.sqrt(2)), (1, -1, math.sqrt(2)), (1, 1, math.sqrt(2))]

    def astar(self, start, goal, smooth: bool = True) -> np.ndarray:
        """Shortest 8-connected path from ``start`` to ``goal`` (xy metres) through free cells.

        Returns ``(P, 2)`` waypoints from start to goal, string-pulled when
        ``smooth`` (waypoints kept only where the line of sight breaks).
        Raises :class:`PathError` naming the problem if either end is blocked or
        no route exists.
        """
        for name, p in (("start", start), ("goal", goal)):
            p = np.asarray(p, float)
            if p.shape != (2,) or not np.all(np.isfinite(p)):
                raise PathError(f"path {name} must be a finite (x, y) pair, got {p!r}")
            if not self.is_free(p):
                raise PathError(f"path {name} {self.explain(p)}")
        s, g = self.cell(start), self.cell(goal)
        blocked, nx, ny = self.blocked, self.nx, self.ny
        h = lambda c: _octile(c, g)
        came, cost = {s: None}, {s: 0.0}
        heap = [(h(s), 0.0, s)]
        while heap:
            _, gc, cur = heapq.heappop(heap)
            if cur == g:
                break
            if gc > cost[cur]:
                continue
            ci, cj = cur
            for di, dj, w in self._NEIGH:
                ni, nj = ci + di, cj + dj
                if not (0 <= ni < nx and 0 <= nj < ny) or blocked[ni, nj]:
                    continue
                if di and dj and (blocked[ci + di, cj] or blocked[ci, cj + dj]):
                    continue  # no corner cutting
                nc = gc + w
                if nc < cost.get((ni, nj), math.inf):
                    cost[(ni, nj)] = nc
                    came[(ni, nj)] = cur
                    heapq.heappush(heap, (nc + h((ni, nj)), nc, (ni, nj)))
        if g not in came:
            raise PathError(f"no walkable route from {tuple(np.round(start, 2))} to {tuple(np.round(goal, 2))} "
                            f"in scene {self.scene.id} with clearance {self.clearance} m")
        cells = [g]
        while came[cells[-1]] is not None:
            cells.append(came[cells[-1]])
        cells.reverse()
        pts = np.array([self.center(c) for c in cells])
        pts[0], pts[-1] = np.asarray(start, float), np.asarray(goal, float)
        return self._string_pull(pts) if smooth else pts

    def line_free(self, a, b) -> bool:
        """Does the segment ``a -> b`` (xy metres) pass through free cells only (sampled every half cell)?"""
        a, b = np.asarray(a, float), np.asarray(b, float)
        n = max(2, int(np.linalg.norm(b - a) / (self.res * 0.5)) + 1)
        p = a + np.linspace(0, 1, n)[:, None] * (b - a)                     # (n, 2)
        i = np.clip((p[:, 0] / self.res).astype(int), 0, self.nx - 1)
        j = np.clip((p[:, 1] / self.res).astype(int), 0, self.ny - 1)
        return not bool(self.blocked[i, j].any())

    # --- every route from one start at once (Dijkstra in scipy) -------------------------------------
    def _graph(self):
        """The free cells as a sparse graph, 8-connected without corner cutting (as A* moves)."""
        if getattr(self, "_csr", None) is None:
            from scipy.sparse import coo_matrix

            free = ~self.blocked
            ids = np.arange(self.nx * self.ny).reshape(self.nx, self.ny)
            rows, cols, w = [], [], []
            for di, dj, cost in self._NEIGH:
                a = (slice(max(0, -di), self.nx - max(0, di)), slice(max(0, -dj), self.ny - max(0, dj)))
                b = (slice(max(0, di), self.nx + min(0, di)), slice(max(0, dj), self.ny + min(0, dj)))
                ok = free[a] & free[b]
                if di and dj:                                   # no corner cutting
                    ok &= free[(b[0], a[1])] & free[(a[0], b[1])]
                rows.append(ids[a][ok]), cols.append(ids[b][ok]), w.append(np.full(int(ok.sum()), cost))
            n = self.nx * self.ny
            self._csr = coo_matrix((np.concatenate(w), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)).tocsr()
        return self._csr

    def routes_from(self, start):
        """Shortest route lengths (m) from ``start`` to every cell ``(nx, ny)`` (inf where unreachable),
        and a function ``route_to(goal)`` giving the string-pulled ``(P, 2)`` route to a reachable goal.
        One Dijkstra instead of one A* per candidate goal."""
        from scipy.sparse.csgraph import dijkstra

        start = np.asarray(start, float)
        if not self.is_free(start):
            raise PathError(f"path start {self.explain(start)}")
        s = self.cell(start)
        dist, pred = dijkstra(self._graph(), indices=s[0] * self.ny + s[1], return_predecessors=True)

        def route_to(goal):
            goal = np.asarray(goal, float)
            g = self.cell(goal)
            k = g[0] * self.ny + g[1]
            if not np.isfinite(dist[k]):
                raise PathError(f"no walkable route from {tuple(np.round(start, 2))} to {tuple(np.round(goal, 2))} "
                                f"in scene {self.scene.id} with clearance {self.clearance} m")
            cells = [k]
            while cells[-1] >= 0 and cells[-1] != s[0] * self.ny + s[1]:
                cells.append(pred[cells[-1]])
            pts = np.array([self.center(divmod(int(c), self.ny)) for c in cells[::-1]])
            pts[0], pts[-1] = start, goal
            return self._string_pull(pts)

        return dist.reshape(self.nx, self.ny) * self.res, route_to

    def _string_pull(self, pts):
        out, i = [pts[0]], 0
        while i < len(pts) - 1:
            j = len(pts) - 1
            while j > i + 1 and not self.line_free(pts[i], pts[j]):
                j -= 1
            out.append(pts[j])
            i = j
        return np.array(out)


def _octile(a, b):
    dx, dy = abs(a[0] - b[0]), abs(a[1] - b[1])
    return max(dx, dy) + (math.sqrt(2) - 1) * min(dx, dy)


def resample_path(path: np.ndarray, n: int) -> np.ndarray:
    """``n`` points evenly spaced in arc length along a polyline ``(P, 2)``."""
    path = np.asarray(path, float)
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] < 1e-9:
        return np.repeat(path[:1], n, axis=0)
    t = np.linspace(0, s[-1], n)
    return np.stack([np.interp(t, s, path[:, 0]), np.interp(t, s, path[:, 1])], -1)
